"""The depth range of the camera that took a scan, from its model and image size.

The D415 sees nothing closer than about 0.45 m at 1280x720 (0.31 m at 848x480); a view
planned nearer than that returns no depth. A scan names its camera (``camera.model``)
and size; a simulated scan may be rendered at a fraction of the mode's size and names
the mode in ``simulator.config``. An unknown camera or size gets the largest minimum
range of its model's modes (the D415's 0.45 m for an unknown model): planning a view too
far costs a little resolution, too near costs the whole view.
"""

from __future__ import annotations

from typing import Any

from cadless.scan.sensor import SENSORS, SensorSpec

#: Used when the model is not one of :data:`cadless.scan.sensor.SENSORS`.
DEFAULT_SENSOR = "d415"


def _spec_of(model: str | None, meta: dict[str, Any]) -> SensorSpec:
    sim = meta.get("simulator") if isinstance(meta.get("simulator"), dict) else {}
    key = sim.get("sensor") if isinstance(sim, dict) else None
    if isinstance(key, str) and key in SENSORS:
        return SENSORS[key]
    for spec in SENSORS.values():
        if model and spec.model == model:
            return spec
    return SENSORS[DEFAULT_SENSOR]


def sensor_range_m(camera: Any, meta: dict[str, Any] | None = None) -> tuple[float, float]:
    """``(min_range_m, max_range_m)`` of the scan's camera (see the module docstring)."""
    meta = meta or {}
    spec = _spec_of(getattr(camera, "model", None), meta)
    modes = dict(spec.modes)
    size = (int(camera.width), int(camera.height))
    if size in modes:
        return float(modes[size]), float(spec.max_range_m)
    sim = meta.get("simulator") if isinstance(meta.get("simulator"), dict) else {}
    res = (sim.get("config") or {}).get("resolution") if isinstance(sim.get("config"), dict) else None
    if isinstance(res, (list, tuple)) and len(res) == 2 and tuple(int(v) for v in res) in modes:
        return float(modes[tuple(int(v) for v in res)]), float(spec.max_range_m)
    scale = sim.get("image_scale") if isinstance(sim, dict) else None
    if isinstance(scale, (int, float)) and scale > 0:
        native = (round(size[0] / scale), round(size[1] / scale))
        if native in modes:
            return float(modes[native]), float(spec.max_range_m)
    return float(max(modes.values())), float(spec.max_range_m)
