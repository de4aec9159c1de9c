"""How Open3D is imported: its Plotly/Dash viewer on first use only, its threads pinned.

1. Faster. 
Open3D 0.20's ``open3d/visualization/__init__.py`` imports ``draw_plotly`` unconditionally,
and that module imports ``dash`` and ``plotly`` (with IPython, requests, pydantic, werkzeug
behind them): about 0.3 s of every ``import open3d`` on a 2-core machine, a fifth of the
whole ``cadless run`` of an 8-view scan, for a notebook viewer cadless never uses.

:func:`install` (called when the ``cadless`` package is imported, before any cadless module
imports Open3D) registers a meta-path finder for exactly that one module. It hands Open3D a
light module whose three public functions (``get_plotly_fig``, ``draw_plotly``,
``draw_plotly_server``) and any other attribute load the real module on first use and
delegate to it, so ``open3d.visualization.draw_plotly(...)`` still works for a user who
calls it. ``CADLESS_EAGER_OPEN3D=1`` turns it off.

2. Repeatable. Open3D's CPU kernels sum in parallel (TBB reductions, OpenMP) in an order
that depends on thread scheduling: the same RGB-D odometry pair solved twice differs by up
to 1e-4 m, and a run's keyframes and metrics then differ from one run to the next. Its
thread pools are sized from the CPU affinity of the thread that imports it, so the import
runs with that thread pinned to one CPU (restored right after: numpy, OpenCV and cadless's
own threads keep every core). Open3D then computes in one thread, bitwise repeatably; on 2
cores its share of a run (fusion, odometry) is about as fast (measured: 8-view fusion 0.28-
0.35 s pinned, 0.35-0.41 s not). ``CADLESS_OPEN3D_THREADS=all`` gives it every core
(faster on large machines, not repeatable).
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
    import open3d.visualization as parent  # start-up: Open3D on first use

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


class _PinnedLoader:
    """Runs the real ``open3d`` package's import with the importing thread on one CPU."""

    def __init__(self, loader: Any):
        self.loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> types.ModuleType | None:
        return self.loader.create_module(spec)

    def exec_module(self, module: types.ModuleType) -> None:
        cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(cpus)})
        try:
            self.loader.exec_module(module)
        finally:
            os.sched_setaffinity(0, cpus)


class _PinFinder:  # the meta-path finder protocol, for the top-level ``open3d`` only
    def find_spec(self, fullname: str, path: Any = None, target: Any = None
                  ) -> importlib.machinery.ModuleSpec | None:
        if fullname != "open3d":
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path)
        if spec is None or spec.loader is None:
            return None
        spec.loader = _PinnedLoader(spec.loader)
        return spec


_PIN_FINDER = _PinFinder()


def pinned() -> bool:
    """Whether Open3D is (or will be) imported single-threaded (see the module docstring)."""
    return _PIN_FINDER in sys.meta_path


def install() -> bool:
    """Register the deferral unless Open3D is already imported or it is turned off.

    Returns True when it is (or already was) in place.
    """
    if ("open3d" not in sys.modules and hasattr(os, "sched_setaffinity") and _PIN_FINDER not in sys.meta_path
            and os.environ.get("CADLESS_OPEN3D_THREADS", "1") != "all"):
        sys.meta_path.insert(0, _PIN_FINDER)
    if _FINDER in sys.meta_path:
        return True
    if os.environ.get("CADLESS_EAGER_OPEN3D", "") not in ("", "0") or TARGET in sys.modules:
        return False
    sys.meta_path.insert(0, _FINDER)
    return True
