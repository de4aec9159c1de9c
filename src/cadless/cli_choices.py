"""Choices of a command-line option read from a registry when first needed.

A leaf of the CLI modules (:mod:`cadless.cli`, :mod:`cadless.cli_rescan`): every command
builds every parser, so a registry is imported only when argparse checks a value of its
option or prints the usage.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator, Sequence


class LazyChoices(Sequence[str]):
    """``choices`` of an option read from a registry when first needed (argparse checks a value
    or prints the usage), so that a command imports only the registries it uses.

    argparse's ``add_argument`` formats the option's usage once to check its metavar, and that
    lists the choices; inside :func:`building` they read as empty then (that text is thrown
    away), so building every parser imports no registry: 0.1-0.2 s off every command's
    start-up on the 2-core VM, before ``cadless run`` starts decoding its frames.
    """

    _building = False

    def __init__(self, names: Callable[[], Iterable[str]]):
        self._names, self._list = names, None

    def _get(self) -> list[str]:
        if self._list is None:
            self._list = list(self._names())
        return self._list

    def __getitem__(self, i):  # noqa: ANN001, ANN204 - Sequence protocol
        return self._get()[i]

    def __len__(self) -> int:
        return len(self._get())

    def __iter__(self) -> Iterator[str]:
        if LazyChoices._building and self._list is None:
            return iter(())
        return iter(self._get())

    def __contains__(self, value: object) -> bool:
        return value in self._get()


@contextlib.contextmanager
def building() -> Iterator[None]:
    """While the parsers are built: :class:`LazyChoices` iterate as empty, unresolved."""
    LazyChoices._building = True
    try:
        yield
    finally:
        LazyChoices._building = False
