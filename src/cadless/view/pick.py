"""``cadless pick RUN``: choose the work areas on the model of a finished run, in a browser.

The page (``static/``) shows the fused model, the workpiece and the tool path. Its tools
turn clicks into job areas (contracts section 5, extended in docs/jobs.md):

======================  ==========================================================
tool                    job area
======================  ==========================================================
face                    ``{mode: face, face: top|front|back|left|right}`` of the clicked point
grow planar / smooth    ``{mode: region, seed_mm: [x, y, z], grow: planar|smooth}``
lasso                   ``{mode: polygon, points_mm: [...], normal: [...]}``
paint                   ``{mode: region, paint_mm: [...], radius_mm: r}``
eyedropper              ``{mode: color, rgb: [r, g, b]}`` of the clicked point
edge                    ``{mode: edges, near_mm: [x, y, z]}``: the detected edge nearest the click
polyline                ``{mode: polyline, points_mm: [...]}``
======================  ==========================================================

The page sends the list of areas (each with its ``path`` and ``process`` in job units) on
every change; :meth:`PickSession.plan` writes it as job YAML, reads that text back exactly
as ``cadless plan --job`` would, and plans it, so what the page shows is what the saved
job re-plans to. :meth:`PickSession.save` writes the YAML and re-plans the run folder like
``cadless plan`` (``trajectory.json``, ``program.script``, ``config.yaml``,
``metrics.json``, ``report.html``).
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from scipy.spatial import cKDTree

from cadless import o3d_adapter
from cadless.config import job_from_dict, load_job, load_run_config
from cadless.errors import ConfigError, InputError
from cadless.pipeline import plan_workpiece, replan
from cadless.trajectory import read_trajectory
from cadless.select.edges import edge_polylines_cached
from cadless.select.regions import face_labels
from cadless.toolpath.job import AreaSpec
from cadless.view import payload
from cadless.view.summary import limit_warnings, program_summary

log = logging.getLogger(__name__)

FACE_NAMES = {0: "top", 1: "front", 2: "back", 3: "left", 4: "right"}
#: Points of the workpiece sent to the page (for the eyedropper and the overlay).
MAX_PAGE_POINTS = 40_000
#: Farthest a click may land from the workpiece and still pick it, metres.
ON_WORKPIECE_M = 0.005
#: Most areas one job may hold from the page.
MAX_AREAS = 50


class PickSession:
    """A finished run folder opened for picking.

    Parameters
    ----------
    folder : path
        A run folder (``model.ply``, ``workpiece.ply``, ``config.yaml``).
    job_path : path, optional
        Job file to start from (if it exists) and to save to; default ``folder/job.yaml``
        (started from the job in ``config.yaml`` when that file does not exist yet).

    Raises
    ------
    InputError
        If the folder is not a finished run or the job file is invalid.
    """

    def __init__(self, folder: str | os.PathLike, job_path: str | os.PathLike | None = None):
        self.folder = Path(folder)
        for name in ("model.ply", "workpiece.ply", "config.yaml"):
            if not (self.folder / name).is_file():
                raise InputError(f"{self.folder}: not a finished run folder ({name} missing); run `cadless run` first")
        self.job_path = Path(job_path) if job_path is not None else self.folder / "job.yaml"
        cfg = load_run_config(self.folder / "config.yaml")
        self.job = load_job(self.job_path) if self.job_path.is_file() else cfg.job
        self.workpiece = o3d_adapter.read_points(self.folder / "workpiece.ply")
        self.model = o3d_adapter.read_mesh(self.folder / "model.ply")
        self.caster = o3d_adapter.RayCaster(self.model)
        self.faces = face_labels(self.workpiece)
        self.tree = cKDTree(self.workpiece.points_m)
        self._lock = threading.Lock()  # one planning at a time
        self._scene: bytes | None = None

    # ----------------------------------------------------------------- what the page shows

    def routes(self) -> dict[tuple[str, str], Any]:
        return {("GET", "/api/info"): lambda body, q: self.info(),
                ("GET", "/api/scene"): lambda body, q: self.scene_bytes(),
                ("GET", "/api/edges"): lambda body, q: self.edges(),
                ("POST", "/api/pick"): lambda body, q: self.pick(_field(body, "rays", list)),
                ("POST", "/api/plan"): lambda body, q: self.plan(_field(body, "areas", list)),
                ("POST", "/api/save"): lambda body, q: self.save(_field(body, "areas", list))}

    def info(self) -> dict[str, Any]:
        """The run, the job file and the limits the page's inputs are held to."""
        lim = self.job.plan_job().limits
        return {"mode": "pick", "run": str(self.folder), "job_path": str(self.job_path),
                "job_exists": self.job_path.is_file(), "areas": self.initial_areas(),
                "limits": {"max_force_n": lim.max_force_n, "max_speed_mm_s": lim.max_speed_m_s * 1e3}}

    def initial_areas(self) -> list[dict[str, Any]]:
        """The starting job's areas, each with its full ``path`` and ``process`` (job units)."""
        j = self.job
        raw = j.areas if j.areas is not None else [j.area]
        out = []
        for a in raw:
            a = dict(a)
            a["path"] = {**j.path, **(a.get("path") or {})}
            a["process"] = {**j.process, **(a.get("process") or {})}
            out.append(a)
        return out

    def scene_bytes(self) -> bytes:
        """Model, workpiece and the run's current tool path, as JSON (built once)."""
        if self._scene is None:
            wp = self.workpiece.points_m
            doc: dict[str, Any] = {"model": payload.mesh(self.model),
                                   "workpiece": payload.points(self.workpiece, MAX_PAGE_POINTS),
                                   "workpiece_box": payload.box(wp.min(axis=0), wp.max(axis=0)),
                                   "trajectory": None}
            if (self.folder / "trajectory.json").is_file():
                try:
                    doc["trajectory"] = payload.trajectory(read_trajectory(self.folder / "trajectory.json"))
                except InputError as exc:
                    log.warning("pick: the run's trajectory is not shown (%s)", exc)
            self._scene = json.dumps(doc, separators=(",", ":")).encode()
        return self._scene

    def edges(self) -> dict[str, Any]:
        """The detected edge polylines (default edge parameters), for the edge tool."""
        d = AreaSpec(mode="edges", angle_rad=np.radians(30.0))
        lines, _ = edge_polylines_cached(self.workpiece, d.angle_rad, d.radius_m, d.min_length_m)
        return {"edges_mm": payload.polylines(lines)}

    def pick(self, rays: list[Any]) -> dict[str, Any]:
        """What each ray (``[ox, oy, oz, dx, dy, dz]``, mm and a direction) hits.

        Returns, per ray, ``None`` (a miss) or the hit ``point_mm`` on the model, the
        outward ``normal``, and when it lands on the workpiece its contract ``face``, the
        ``rgb`` (0..255) of the nearest workpiece point and ``on_workpiece`` true.
        """
        if not rays or len(rays) > 5000:
            raise InputError(f"rays: expected 1 to 5000 rays, got {len(rays)}")
        r = np.asarray(rays, dtype=np.float64)
        if r.ndim != 2 or r.shape[1] != 6 or not np.all(np.isfinite(r)):
            raise InputError("rays: expected [ox, oy, oz, dx, dy, dz] per ray (finite numbers)")
        hits, tri = self.caster.cast(r[:, :3] * 1e-3, r[:, 3:])
        out: list[dict[str, Any] | None] = []
        ok = tri >= 0
        d, idx = self.tree.query(np.where(ok[:, None], hits, 0.0))
        for k in range(len(r)):
            if not ok[k]:
                out.append(None)
                continue
            tri_v = self.model.vertices_m[self.model.triangles[tri[k]]]
            n = np.cross(tri_v[1] - tri_v[0], tri_v[2] - tri_v[0])
            n = n / max(np.linalg.norm(n), 1e-12)
            if n @ r[k, 3:] > 0:
                n = -n
            hit = {"point_mm": np.round(hits[k] * 1e3, 2).tolist(), "normal": np.round(n, 4).tolist(),
                   "on_workpiece": bool(d[k] <= ON_WORKPIECE_M)}
            if hit["on_workpiece"]:
                hit["face"] = FACE_NAMES.get(int(self.faces[idx[k]]), "bottom")
                hit["rgb"] = [int(v) for v in np.round(self.workpiece.colors[idx[k]] * 255)]
            out.append(hit)
        return {"hits": out}

    # -------------------------------------------------------------------- planning, saving

    def job_text(self, areas: list[Any]) -> str:
        """The job file for ``areas`` (the starting job's tool, limits and cell kept)."""
        if not areas or len(areas) > MAX_AREAS:
            raise ConfigError(f"areas: expected 1 to {MAX_AREAS} areas, got {len(areas)}")
        doc: dict[str, Any] = {"path": dict(self.job.path), "process": dict(self.job.process), "areas": areas}
        for key in ("tool", "limits"):
            if getattr(self.job, key) is not None:
                doc[key] = getattr(self.job, key)
        cell = self.job.to_yaml_dict().get("cell")
        if cell is not None:
            doc["cell"] = cell
        head = (f"# cadless job written by `cadless pick {self.folder}` (docs/jobs.md); re-plan with\n"
                f"#   cadless plan {self.folder} --job {self.job_path}\n")
        return head + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=120)

    def _parse(self, text: str) -> Any:
        """The job exactly as ``cadless plan --job`` reads the saved file."""
        return job_from_dict(yaml.safe_load(text), str(self.job_path))

    def plan(self, areas: list[Any]) -> dict[str, Any]:
        """Plan ``areas`` on the workpiece; the result the page draws (never raises on a bad job)."""
        t0 = time.perf_counter()
        try:
            text = self.job_text(areas)
            job = self._parse(text)
        except ConfigError as exc:
            return {"ok": False, "error": " ".join(str(exc).split()), "warnings": [], "job_yaml": None}
        with self._lock:
            planning = plan_workpiece(self.workpiece, job.plan_job(), raise_errors=False)
        res: dict[str, Any] = {"ok": planning.trajectory is not None, "error": planning.info.get("error"),
                               "warnings": [], "job_yaml": text, "info": planning.info,
                               "time_s": round(time.perf_counter() - t0, 3)}
        if planning.trajectory is not None:
            res["trajectory"] = payload.trajectory(planning.trajectory)
            res["summary"] = program_summary(planning.trajectory)
            res["warnings"] = limit_warnings(planning.trajectory, job.plan_job().limits)
        return res

    def save(self, areas: list[Any]) -> dict[str, Any]:
        """Write the job file and re-plan the run folder with it (like ``cadless plan``).

        Raises
        ------
        CadlessError
            A bad job or a failed plan: nothing is written then.
        """
        text = self.job_text(areas)
        job = self._parse(text)
        with self._lock:
            planning = replan(self.folder, job, overwrite=True)  # Save is the user's explicit word
            self.job_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.job_path.with_name(f".{self.job_path.name}.tmp")
            tmp.write_text(text)
            os.replace(tmp, self.job_path)
            self.job = job
            self._scene = None
        written = [str(self.job_path)] + [str(self.folder / n) for n in
                                          ("trajectory.json", "program.script", "config.yaml", "report.html")]
        log.info("pick: saved %s and re-planned %s", self.job_path, self.folder)
        return {"ok": True, "job_path": str(self.job_path), "written": written, "info": planning.info}


def _field(body: Any, key: str, kind: type) -> Any:
    if not isinstance(body, dict) or not isinstance(body.get(key), kind):
        raise InputError(f"request: expected a JSON object with {key!r} ({kind.__name__})")
    return body[key]


def serve_pick(folder: str | os.PathLike, job_path: str | os.PathLike | None = None, host: str = "127.0.0.1",
               port: int = 8766) -> Any:
    """A started :class:`~cadless.view.server.ViewServer` for ``folder`` (stop it when done)."""
    from cadless.view.server import ViewServer  # the server module knows no session: no cycle, kept local

    return ViewServer(PickSession(folder, job_path), host, port).start()

