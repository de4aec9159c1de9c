"""Live progress for long stages: a tqdm bar on a terminal, silent otherwise."""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def progress(items: Iterable[T], desc: str, total: int | None = None, enabled: bool | None = None) -> Iterator[T]:
    """Iterate ``items`` with a progress bar on stderr when it is a terminal.

    ``enabled`` forces the bar on or off; by default it shows only on a TTY, so logs and
    CI output stay clean.
    """
    show = sys.stderr.isatty() if enabled is None else enabled
    if not show:
        yield from items
        return
    from tqdm import tqdm  # start-up: tqdm only for a progress bar

    yield from tqdm(items, desc=desc, total=total, leave=False, unit="frame", dynamic_ncols=True)


@contextlib.contextmanager
def progress_callback(desc: str, enabled: bool | None = None) -> Iterator[Callable[[float], None]]:
    """A ``callback(fraction_done)`` driving a 0-100 % bar on a terminal (a no-op otherwise)."""
    show = sys.stderr.isatty() if enabled is None else enabled
    if not show:
        yield lambda fraction: None
        return
    from tqdm import tqdm  # start-up: tqdm only for a progress bar

    bar = tqdm(total=100, desc=desc, leave=False, unit="%", dynamic_ncols=True)

    def update(fraction: float) -> None:
        bar.n = int(round(100 * min(max(fraction, 0.0), 1.0)))
        bar.refresh()

    try:
        yield update
    finally:
        bar.close()
