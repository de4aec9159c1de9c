"""Reading JSON files at the boundary with one-line errors that name the file."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from cadless.errors import InputError


def read_json(path: str | os.PathLike, missing: str = "file not found") -> Any:
    """Parse the JSON file at ``path``.

    Raises
    ------
    InputError
        ``"<path>: <missing>"`` when the file does not exist; ``cannot read`` when it
        cannot be read or decoded; ``invalid JSON (<what> at line <n>)`` otherwise.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: {missing}")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{p}: cannot read ({exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{p}: invalid JSON ({exc.msg} at line {exc.lineno})") from None
