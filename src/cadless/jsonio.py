"""Reading JSON files (and 4x4 matrix files) at the boundary with one-line errors that name the file.

The file must be a regular file (a FIFO would block) of at most :data:`MAX_JSON_BYTES`;
nesting too deep for the decoder is an input error like any other malformed JSON.
:func:`read_matrix_file` reads a rigid transform given as text or JSON (``--cad2base``,
``--cam2flange``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from cadless.errors import InputError
from cadless.geometry import check_transform
from cadless.safeio import read_text_bounded

#: Largest JSON document read (bytes): a scan.json of 100,000 frames is about 60 MB.
MAX_JSON_BYTES = 256 << 20


def parse_json(text: str, where: str) -> Any:
    """Parse JSON text; ``InputError("<where>: invalid JSON (...)")`` on any malformation."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{where}: invalid JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise InputError(f"{where}: invalid JSON (nested too deeply)") from None
    except ValueError as exc:  # e.g. an integer literal with too many digits
        raise InputError(f"{where}: invalid JSON ({str(exc)[:100]})") from None


def read_json(path: str | os.PathLike, missing: str = "file not found", max_bytes: int = MAX_JSON_BYTES) -> Any:
    """Parse the JSON file at ``path``.

    Raises
    ------
    InputError
        ``"<path>: <missing>"`` when the file does not exist; ``cannot read`` when it
        cannot be read or decoded, is not a regular file or is larger than ``max_bytes``;
        ``invalid JSON (<what> at line <n>)`` otherwise.
    """
    text = read_text_bounded(path, max_bytes, "file", missing)
    return parse_json(text, str(path))


def read_matrix_file(path: str | os.PathLike) -> np.ndarray:
    """Read a rigid 4x4 matrix from a text or JSON file.

    Text: four lines of four numbers (whitespace or commas between them); ``#`` starts a
    comment; blank lines are ignored. JSON: a nested 4x4 list, or an object with exactly
    one field holding a 4x4 nested list (e.g. ``{"cad2base": [[...], ...]}``).

    Parameters
    ----------
    path : path

    Returns
    -------
    (4, 4) float64
        The validated rigid transform.

    Raises
    ------
    InputError
        If the file is missing or unreadable, is neither format, or the matrix is not 4x4,
        not finite, or not rigid. The message names the file.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: matrix file not found")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read matrix file ({exc})") from None
    stripped = text.strip()
    if not stripped:
        raise InputError(f"{p}: matrix file is empty")
    if stripped[0] in "[{":
        try:
            data = json.loads(stripped)
        except json.JSONDecodeError as exc:
            raise InputError(f"{p}: invalid JSON ({exc.msg} at line {exc.lineno})") from None
        if isinstance(data, dict):
            fields = [k for k, v in data.items() if _is_4x4_list(v)]
            if len(fields) != 1:
                raise InputError(
                    f"{p}: expected a JSON object with exactly one 4x4 matrix field, found "
                    f"{len(fields)} among keys {sorted(data)}"
                )
            return check_transform(data[fields[0]], f"{p} field {fields[0]!r}")
        return check_transform(data, str(p))
    rows = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        try:
            rows.append([float(x) for x in line.split()])
        except ValueError:
            raise InputError(f"{p}: expected numbers, got line {line!r}") from None
    if len(rows) != 4 or any(len(r) != 4 for r in rows):
        raise InputError(f"{p}: expected 4 lines of 4 numbers, got rows of lengths {[len(r) for r in rows]}")
    return check_transform(rows, str(p))


def _is_4x4_list(v: object) -> bool:
    return isinstance(v, list) and len(v) == 4 and all(isinstance(r, list) and len(r) == 4 for r in v)
