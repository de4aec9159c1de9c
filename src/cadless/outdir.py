"""Write an output folder atomically: into a hidden temporary sibling, renamed at the end.

A command that fails half-way leaves no folder that looks complete: the temporary folder is
removed and the target is untouched.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from cadless.errors import InputError


@contextlib.contextmanager
def atomic_output_dir(target: str | os.PathLike, overwrite: bool = True) -> Iterator[Path]:
    """Yield a temporary folder that becomes ``target`` when the block ends without error.

    Parameters
    ----------
    target : path
        The folder to create. Its parent is created if missing.
    overwrite : bool
        Replace an existing ``target`` (only after the new one is complete). If False, an
        existing non-empty ``target`` raises :class:`InputError` before any work.

    Raises
    ------
    InputError
        If ``target`` exists as a file, or exists non-empty and ``overwrite`` is False.
    """
    target = Path(target).absolute()
    if target.exists() and not target.is_dir():
        raise InputError(f"{target}: output path exists and is not a folder")
    if target.exists() and any(target.iterdir()) and not overwrite:
        raise InputError(f"{target}: output folder exists and is not empty (use --overwrite)")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if target.exists():
        old = target.parent / f".{target.name}.old-{os.getpid()}"
        os.replace(target, old)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
