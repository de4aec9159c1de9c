"""Write an output folder (or one file) atomically: into a hidden temporary sibling, swapped in at the end.

The guarantees (tested with real ``kill -9`` of running commands):

* **The old result or the new one, never a mix.** The new folder is written into
  ``.NAME.tmp-PID-XXXX`` beside the target. When it is complete, it is exchanged with the
  target in one ``renameat2(RENAME_EXCHANGE)`` system call (Linux 3.15+, ext4, xfs,
  btrfs, tmpfs): at every instant the target is either the complete old folder or the
  complete new one. The old folder (now under the temporary name) is then deleted. Where
  the exchange is not available the target is renamed aside to ``.NAME.old-PID`` first,
  and the next start puts it back if the process died between the two renames.
* **A failure leaves the target untouched.** An exception (or SIGTERM/SIGHUP, which the
  command line turns into one) removes the temporary folder; the target is as it was.
* **Nothing stale survives the next start.** Every call first removes the temporary and
  aside folders of the same target whose process is no longer alive (the PID is in the
  name; folders of a process still running are left alone).
* **One overwrite rule.** An existing non-empty target is replaced only with
  ``overwrite=True`` (the commands' ``--overwrite``); otherwise :class:`InputError` is raised
  before any work.

This protects against a crashed or killed process, not against a power cut (files are not
fsync'ed). Python has no binding for ``renameat2``, so it is called through ``ctypes``.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import logging
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from cadless.errors import InputError

log = logging.getLogger(__name__)

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _renameat2() -> object | None:
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _renameat2()


def exchange_paths(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Atomically swap two existing paths; False where the system cannot (nothing changed).

    Raises
    ------
    OSError
        Any failure other than "not supported" (missing path, permissions).
    """
    if _RENAMEAT2 is None:
        return False
    r = _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if r == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), os.fspath(a))


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def stale_siblings(target: Path) -> tuple[list[Path], list[Path]]:
    """(temporary folders, aside folders) of ``target`` left by processes no longer alive.

    Temporary: ``.NAME.tmp-PID-*`` (and the PID-less ``.NAME.tmp-*`` of older versions);
    aside: ``.NAME.old-PID``.
    """
    pat = re.compile(r"^\." + re.escape(target.name) + r"\.(tmp|old)-(\d+)?")
    tmps, olds = [], []
    try:
        entries = list(target.parent.iterdir())
    except OSError:
        return [], []
    for p in entries:
        m = pat.match(p.name)
        if not m:
            continue
        pid = m.group(2)
        if m.group(1) == "tmp" and pid is not None and not p.name[m.end():].startswith("-"):
            pid = None   # an old-style random suffix that happens to start with digits
        if pid is not None and _pid_alive(int(pid)):
            continue
        (tmps if m.group(1) == "tmp" else olds).append(p)
    return tmps, olds


def clean_stale(target: str | os.PathLike) -> list[Path]:
    """Remove what dead processes left beside ``target``; put an aside folder back if needed.

    If the target is missing and an aside folder (``.NAME.old-PID``) exists, the process
    died between renaming the old result aside and renaming the new one in: the old result
    is renamed back (the new one is not known to be complete). Returns what was removed.
    """
    target = Path(target).absolute()
    tmps, olds = stale_siblings(target)
    if olds and not target.exists():
        newest = max(olds, key=lambda p: p.stat().st_mtime)
        os.rename(newest, target)
        log.warning("%s: restored the previous result from %s (an earlier command was killed)", target, newest.name)
        olds.remove(newest)
    for p in tmps + olds:
        shutil.rmtree(p, ignore_errors=True)
        log.info("removed %s (left by a command that was killed)", p)
    return tmps + olds


def check_overwrite(target: str | os.PathLike, overwrite: bool, what: str = "output folder") -> Path:
    """Refuse an existing non-empty ``target`` unless ``overwrite``; returns it absolute.

    What killed commands left beside ``target`` is cleaned first (:func:`clean_stale`), so
    a result restored from an aside folder counts as existing.

    Raises
    ------
    InputError
        ``target`` exists as a file, or is a non-empty folder and ``overwrite`` is False.
    """
    target = Path(target).absolute()
    if target.parent.is_dir():
        clean_stale(target)
    if target.exists() and not target.is_dir():
        raise InputError(f"{target}: output path exists and is not a folder")
    if not overwrite and target.is_dir() and any(target.iterdir()):
        raise InputError(f"{target}: {what} exists and is not empty; pass --overwrite to replace it")
    return target


@contextlib.contextmanager
def atomic_output_dir(target: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that replaces ``target`` when the block ends without error.

    Parameters
    ----------
    target : path
        The folder to create. Its parent is created if missing.
    overwrite : bool
        Replace an existing non-empty ``target`` (only once the new one is complete). If
        False, an existing non-empty ``target`` raises :class:`InputError` before any work.

    Raises
    ------
    InputError
        If ``target`` exists as a file, or exists non-empty and ``overwrite`` is False.
    """
    target = Path(target).absolute()
    target.parent.mkdir(parents=True, exist_ok=True)
    target = check_overwrite(target, overwrite)
    prefix = f".{target.name}.tmp-{os.getpid()}-"
    try:  # from before its creation: a SIGTERM anywhere after mkdtemp made it must remove it too
        tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=target.parent))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)
        yield tmp
    except BaseException:
        # By name, not by `tmp`: the signal may have come before mkdtemp returned it.
        for name in os.listdir(target.parent):
            if name.startswith(prefix):
                shutil.rmtree(target.parent / name, ignore_errors=True)
        raise
    commit_dir(tmp, target)


def commit_dir(tmp: Path, target: Path) -> None:
    """Put the complete folder ``tmp`` at ``target`` (see the module docstring)."""
    if not target.exists():
        os.rename(tmp, target)
        return
    if exchange_paths(tmp, target):
        shutil.rmtree(tmp, ignore_errors=True)   # the old result, now under the temporary name
        return
    old = target.parent / f".{target.name}.old-{os.getpid()}"
    os.rename(target, old)
    os.rename(tmp, target)
    shutil.rmtree(old, ignore_errors=True)


def link_tree(src: Path, dst: Path, skip: set[str]) -> None:
    """Fill the existing folder ``dst`` with hard links to ``src``'s files (copies where a
    link is refused), except the top-level names in ``skip``."""
    def link_or_copy(a: str, b: str) -> None:
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    for entry in src.iterdir():
        if entry.name in skip:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.copytree(entry, dst / entry.name, symlinks=True, copy_function=link_or_copy)
        elif entry.is_symlink():
            os.symlink(os.readlink(entry), dst / entry.name)
        else:
            link_or_copy(str(entry), str(dst / entry.name))


def write_atomic(path: str | os.PathLike, text: str) -> Path:
    """Replace the file ``path`` with ``text`` atomically (the one way cadless rewrites a file).

    The text goes to a new temporary sibling ``.NAME.tmp-PID-XXXXXXXX`` (created like any
    file, under the umask; an existing target's permission bits are kept) that is renamed
    over ``path`` (``os.replace``). A reader sees the old file or the new one, never a
    part; an exception leaves the old one and no temporary file (a killed process's may
    remain, hidden).

    Returns
    -------
    Path
        ``path``.
    """
    target = Path(path)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}-{os.urandom(4).hex()}")
    try:
        with open(tmp, "x", encoding="utf-8") as fh:
            fh.write(text)
        if target.exists():
            with contextlib.suppress(OSError):
                os.chmod(tmp, target.stat().st_mode & 0o777)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target
