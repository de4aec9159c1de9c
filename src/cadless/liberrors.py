"""Failures inside Open3D, OpenCV and MuJoCo as one-line stage errors.

The libraries report trouble as ``RuntimeError("\\x1b[1;31m[Open3D Error] (void
open3d::...::DepthTouchCPU(...)) /root/Open3D/cpp/...cpp:123: No block is touched in TSDF
volume ...\\x1b[0;m")``, ``cv2.error("OpenCV(5.1) /io/opencv/...: error: (-215:Assertion
failed) ...")`` or ``mujoco.FatalError``: colour codes, C++ signatures and build paths that
tell a user nothing. :func:`library_errors` turns them into a
:class:`~cadless.errors.StageError` naming the stage, the frame and what to change, with
the library's own words (cleaned by :func:`clean_library_message`) at the end.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Iterator
from contextlib import contextmanager

from cadless.errors import CadlessError, StageError

_ANSI = re.compile(r"\x1b\[[0-9;]*m")
#: "[Open3D Error] (signature) /path/file.cpp:123: message" -> "message"
_OPEN3D = re.compile(r"\[Open3D (?:Error|WARNING)\](?:.*?\.(?:cpp|h|hpp|cu):\d+:)?\s*", re.S)
#: "OpenCV(5.1.0) /path/file.cpp:123: error: (-215:Assertion failed) message in function 'f'"
_OPENCV = re.compile(r"OpenCV\([^)]*\)\s*\S+:\d+:\s*error:\s*", re.S)


def clean_library_message(exc: BaseException) -> str:
    """The library's message on one line, without colour codes, signatures or source paths."""
    text = _ANSI.sub("", str(exc) or type(exc).__name__)
    text = _OPEN3D.sub("", text)
    text = _OPENCV.sub("", text)
    return " ".join(text.split()).strip() or type(exc).__name__


def is_library_error(exc: BaseException) -> bool:
    """Whether ``exc`` is a library's report of a failure (not a bug in the calling code).

    Open3D's C++ errors (a ``RuntimeError`` tagged ``[Open3D Error]``), ``cv2.error`` and
    ``mujoco.FatalError``. A plain ``RuntimeError`` (a wrong argument type from a binding,
    a bug of cadless) is not: it stays an internal error, with its traceback under --debug.
    """
    if isinstance(exc, RuntimeError) and "[Open3D" in str(exc):
        return True
    for module, name in (("cv2", "error"), ("mujoco", "FatalError")):
        t = getattr(sys.modules.get(module), name, None)
        if isinstance(t, type) and isinstance(exc, t):
            return True
    return False


@contextmanager
def library_errors(stage: str, what: str = "", hint: str = "", frame: int | None = None) -> Iterator[None]:
    """Raise a one-line :class:`StageError` for a library failure inside the ``with`` block.

    Parameters
    ----------
    stage : str
        The pipeline stage (``"fusion"``, ``"poses"``, ``"evaluate"``), first in the message.
    what : str
        The operation that failed (``"TSDF integration"``).
    hint : str
        What the user can change.
    frame : int, optional
        The frame being processed.

    Raises
    ------
    StageError
        ``"{stage}: {what} failed (frame {frame}): {library message}; {hint}"``. Errors of
        cadless itself (:class:`CadlessError`) pass through unchanged.
    """
    try:
        yield
    except CadlessError:
        raise
    except Exception as exc:  # noqa: BLE001 - only library failures are translated, the rest re-raised
        if not is_library_error(exc):
            raise
        where = f" (frame {frame})" if frame is not None else ""
        op = f"{what} failed" if what else "failed"
        raise StageError(f"{stage}: {op}{where}: {clean_library_message(exc)}" + (f"; {hint}" if hint else "")) \
            from None
