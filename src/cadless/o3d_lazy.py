"""A faster ``import open3d``: Open3D's Plotly/Dash viewer is loaded on first use only.

Open3D 0.20's ``open3d/visualization/__init__.py`` imports ``draw_plotly`` unconditionally,
and that module imports ``dash`` and ``plotly`` (with IPython, requests, pydantic, werkzeug
behind them): about 0.3 s of every ``import open3d`` on a 2-core machine, a fifth of the
whole ``cadless run`` of an 8-view scan, for a notebook viewer cadless never uses.

:func:`install` (called when the ``cadless`` package is imported, before any cadless module
imports Open3D) registers a meta-path finder for exactly that one module. It hands Open3D a
light module whose three public functions (``get_plotly_fig``, ``draw_plotly``,
``draw_plotly_server``) and any other attribute load the real module on first use and
delegate to it, so ``open3d.visualization.draw_plotly(...)`` still works for a user who
calls it. Nothing else of Open3D is touched. ``CADLESS_EAGER_OPEN3D=1`` turns it off.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import sys
import types
from typing import Any

TARGET = "open3d.visualization.draw_plotly"
PUBLIC = ("get_plotly_fig", "draw_plotly", "draw_plotly_server")


class _DeferredModule(types.ModuleType):
    """Stands in for :data:`TARGET` until something of it is used."""

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(load_real(), name)


def load_real() -> types.ModuleType:
    """The real :data:`TARGET` module, imported now (once) and put in ``sys.modules``."""
    current = sys.modules.get(TARGET)
    if current is not None and not isinstance(current, _DeferredModule):
        return current
    import open3d.visualization as parent

    spec = importlib.machinery.PathFinder.find_spec(TARGET, parent.__path__)
    if spec is None or spec.loader is None:
        raise ImportError(f"{TARGET}: not found beside {parent.__file__}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[TARGET] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        if current is not None:
            sys.modules[TARGET] = current
        raise
    return module


def _forwarder(name: str) -> Any:
    def call(*args: Any, **kwargs: Any) -> Any:
        return getattr(load_real(), name)(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__doc__ = f"Open3D's ``{name}``, imported on first call (see :mod:`cadless.o3d_lazy`)."
    return call


class _Loader:  # the loader protocol (importlib.abc costs 20 ms to import)
    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType:
        return _DeferredModule(spec.name)

    def exec_module(self, module: types.ModuleType) -> None:
        for name in PUBLIC:
            setattr(module, name, _forwarder(name))


class _Finder:  # the meta-path finder protocol
    def find_spec(self, fullname: str, path: Any = None, target: Any = None
                  ) -> importlib.machinery.ModuleSpec | None:
        if fullname != TARGET:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Loader())


_FINDER = _Finder()


def install() -> bool:
    """Register the deferral unless Open3D is already imported or it is turned off.

    Returns True when it is (or already was) in place.
    """
    if _FINDER in sys.meta_path:
        return True
    if os.environ.get("CADLESS_EAGER_OPEN3D", "") not in ("", "0") or TARGET in sys.modules:
        return False
    sys.meta_path.insert(0, _FINDER)
    return True
