"""The built-in area selectors: which part of the workpiece to work.

A selector maps the extracted workpiece (a :class:`~cadless.surface.PointSet` in the base
frame) and an :class:`~cadless.jobspec.AreaSpec` to a list of
:class:`~cadless.select.types.Region` (one per separate piece: a face, a coloured spot, an
edge polyline). :mod:`cadless.select.modes` bundles each with the reader of its job-file
keys and its description (:data:`cadless.select.modes.BUILTIN`). A selector that finds nothing raises :class:`~cadless.errors.EmptyRegionError` naming the
mode, its parameters and what it found instead.

Face semantics (contracts section 5): ``top`` has its outward normal within
``top_tolerance`` of base +z; ``front`` is the side face whose outward normal points most
toward the robot base (the base-frame origin), ``back`` the opposite one, ``left`` and
``right`` as seen from the base looking at the workpiece. A side face is the largest
connected piece of the points in its 90-degree sector whose normals lie within 30 degrees
of the sector's dominant normal.
"""

from __future__ import annotations

import math

import numpy as np

from cadless.errors import EmptyRegionError
from cadless.jobspec import AreaSpec
from cadless.segment.filters import cluster_labels
from cadless.select import drawn
from cadless.select.color import delta_e, srgb_to_lab
from cadless.select.types import Region
from cadless.spatial import KDTree
from cadless.surface import PointSet

#: Cell of the connected-component clustering of selected points, metres.
CLUSTER_CELL_M = 0.003
#: Smallest piece (points) a face or spot selection keeps.
MIN_REGION_POINTS = 20
#: Faces of ``face`` mode (contracts section 5).
FACES = ("top", "front", "back", "left", "right")
#: Largest neighbourhood of the edge score, mm: the score averages normals over it (the
#: default 4 mm is about 3 voxels); a radius of several centimetres spans whole faces of a
#: small part and makes the neighbour search quadratic in the points.
MAX_EDGE_RADIUS_MM = 20.0


def top_mask(normals: np.ndarray, tolerance_rad: float) -> np.ndarray:
    """(N,) bool: outward normals within ``tolerance_rad`` of base +z."""
    return normals[:, 2] >= math.cos(tolerance_rad)


def _largest_piece(points: PointSet, mask: np.ndarray) -> np.ndarray:
    """The mask reduced to its largest connected piece."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return mask
    labels = cluster_labels(points.points_m[idx], CLUSTER_CELL_M)
    out = np.zeros(len(mask), bool)
    out[idx[labels == 0]] = True
    return out


def _fmt_mm(v: np.ndarray) -> str:
    return "[" + ", ".join(f"{x * 1e3:.0f}" for x in v) + "] mm"


def select_center(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """The papers' centre area: the xy centroid of the top face +- half ``size_m``."""
    top = _largest_piece(workpiece, top_mask(workpiece.normals, spec.top_tolerance_rad))
    if top.sum() < MIN_REGION_POINTS:
        raise EmptyRegionError(f"area {spec.describe()}: no top face (only {int(top.sum())} of {len(workpiece)} "
                               f"points face up within {math.degrees(spec.top_tolerance_rad):.0f} deg of +z)")
    centroid = workpiece.points_m[top, :2].mean(axis=0)
    c, s = math.cos(spec.angle_rad), math.sin(spec.angle_rad)
    d = workpiece.points_m[:, :2] - centroid
    u, v = d @ np.array([c, s]), d @ np.array([-s, c])
    mask = top & (np.abs(u) <= spec.size_m[0] / 2) & (np.abs(v) <= spec.size_m[1] / 2)
    if mask.sum() < MIN_REGION_POINTS:
        raise EmptyRegionError(f"area {spec.describe()}: only {int(mask.sum())} top-face points within the "
                               f"rectangle around the top face's centroid {_fmt_mm(centroid)}")
    return [Region(workpiece.subset(mask), spec.label)]


def face_directions(workpiece: PointSet, side: np.ndarray) -> dict[str, np.ndarray]:
    """Outward horizontal directions of the front, back, left and right faces.

    ``front`` points from the workpiece toward the robot base (the origin); when the side
    normals show a dominant rectangular layout (a box, at any yaw), the directions snap to
    the face normals: front is the face normal nearest to the base direction.
    """
    c = workpiece.points_m[:, :2].mean(axis=0)
    to_base = -c / max(np.linalg.norm(c), 1e-9)
    h = workpiece.normals[side, :2]
    w = np.linalg.norm(h, axis=1)
    phi = np.arctan2(h[:, 1], h[:, 0])
    res = (w * np.exp(4j * phi)).sum() / max(w.sum(), 1e-12)
    front = to_base
    if abs(res) > 0.3:  # a rectangular layout: 4 face normals 90 deg apart
        axis0 = np.angle(res) / 4.0
        cands = [np.array([math.cos(axis0 + k * math.pi / 2), math.sin(axis0 + k * math.pi / 2)]) for k in range(4)]
        front = max(cands, key=lambda a: float(a @ to_base))
    look = -front  # from the base towards the workpiece
    right = np.array([look[1], -look[0]])  # look x up(z), in the plane
    return {"front": front, "back": -front, "right": right, "left": -right}


def _dominant_normal(normals: np.ndarray, mask: np.ndarray, window_rad: float = math.radians(25.0),
                     keep_rad: float = math.radians(30.0)) -> np.ndarray:
    """The mask reduced to the points within ``keep_rad`` of its dominant normal.

    The dominant normal is found by mean shift from the mean normal (window ``window_rad``),
    so a strip of a neighbouring surface that falls into the same 90-degree sector (the
    steep end of a curved top next to a vertical side) is not part of the face.
    """
    if mask.sum() < MIN_REGION_POINTS:
        return mask
    nm = normals[mask]
    ref = nm.mean(axis=0)
    ref /= max(np.linalg.norm(ref), 1e-12)
    for _ in range(5):
        near = nm @ ref >= math.cos(window_rad)
        if near.sum() < MIN_REGION_POINTS:
            break
        new = nm[near].mean(axis=0)
        ref = new / max(np.linalg.norm(new), 1e-12)
    out = mask.copy()
    out[mask] = nm @ ref >= math.cos(keep_rad)
    return out


def select_face(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """One face by outward normal direction (contracts section 5)."""
    n = workpiece.normals
    if spec.face == "top":
        mask = top_mask(n, spec.top_tolerance_rad)
        found = "faces up"
    else:
        side = (n[:, 2] < math.cos(spec.top_tolerance_rad)) & (n[:, 2] > -0.5)
        dirs = face_directions(workpiece, side)
        h = n[:, :2] / np.maximum(np.linalg.norm(n[:, :2], axis=1, keepdims=True), 1e-12)
        mask = side & (h @ dirs[spec.face] >= math.cos(math.radians(45.0)))
        mask = _dominant_normal(n, mask)
        found = f"face toward {np.round(dirs[spec.face], 2).tolist()} (base xy)"
    mask = _largest_piece(workpiece, mask)
    if mask.sum() < MIN_REGION_POINTS:
        counts = {}
        if spec.face != "top":
            for k, dv in dirs.items():
                counts[k] = int((side & (h @ dv >= math.cos(math.radians(45.0)))).sum())
        counts["top"] = int(top_mask(n, spec.top_tolerance_rad).sum())
        raise EmptyRegionError(f"area {spec.describe()}: only {int(mask.sum())} points whose normal {found}; "
                               f"points per face: {counts}")
    return [Region(workpiece.subset(mask), f"{spec.label} {spec.face}")]


def select_color(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """Spots of a reference colour: CIELAB Delta E (CIE76) within ``tolerance``."""
    lab = srgb_to_lab(workpiece.colors)
    ref = srgb_to_lab(np.asarray(spec.rgb) / 255.0)
    de = delta_e(lab, ref)
    mask = de <= spec.tolerance
    regions = []
    if mask.any():
        idx = np.flatnonzero(mask)
        labels = cluster_labels(workpiece.points_m[idx], CLUSTER_CELL_M)
        area_per_point = _point_area_m2(workpiece)
        for k in range(labels.max() + 1):
            members = idx[labels == k]
            if len(members) < MIN_REGION_POINTS or len(members) * area_per_point < spec.min_area_m2:
                continue
            regions.append(Region(workpiece.subset(members), f"{spec.label}[{len(regions)}]"))
    if not regions:
        i = int(np.argmin(de))
        near = np.round(workpiece.colors[i] * 255).astype(int).tolist()
        typical = np.round(np.median(workpiece.colors, axis=0) * 255).astype(int).tolist()
        raise EmptyRegionError(
            f"area {spec.describe()}: no spot of that colour ({int(mask.sum())} points within Delta E "
            f"{spec.tolerance:g}, none forming a spot of {spec.min_area_m2 * 1e6:g} mm2); nearest colour "
            f"present rgb {near} at Delta E {de[i]:.1f}; the workpiece is mostly rgb {typical}")
    return regions


def _point_area_m2(workpiece: PointSet) -> float:
    sample = workpiece.points_m[:: max(1, len(workpiece) // 2000)]
    d, _ = KDTree(workpiece.points_m).query(sample, k=2)
    return float(np.median(d[:, 1]) ** 2)


def face_labels(workpiece: PointSet, top_tolerance_rad: float = math.radians(45.0)) -> np.ndarray:
    """(N,) int: 0 top, 1 front, 2 back, 3 left, 4 right, -1 facing down (see :func:`face_directions`)."""
    n = workpiece.normals
    top = top_mask(n, top_tolerance_rad)
    side = ~top & (n[:, 2] > -0.5)
    dirs = face_directions(workpiece, side)
    h = n[:, :2] / np.maximum(np.linalg.norm(n[:, :2], axis=1, keepdims=True), 1e-12)
    scores = np.stack([h @ dirs[k] for k in ("front", "back", "left", "right")], axis=1)
    labels = np.where(side, 1 + np.argmax(scores, axis=1), -1)
    labels[top] = 0
    return labels


def select_box(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """The points inside a base-frame box, on the face most of them belong to.

    A box that cuts across an edge would otherwise give a region whose normals turn by 90
    degrees, which one zigzag cannot cover with the tool square to the surface.
    """
    lo, hi = np.asarray(spec.min_m), np.asarray(spec.max_m)
    inside = np.all((workpiece.points_m >= lo) & (workpiece.points_m <= hi), axis=1)
    mask = inside
    if inside.sum() >= MIN_REGION_POINTS:
        labels = face_labels(workpiece)
        counts = np.bincount(labels[inside] + 1, minlength=6)
        mask = _largest_piece(workpiece, inside & (labels == int(np.argmax(counts)) - 1))
    if mask.sum() < MIN_REGION_POINTS:
        wlo, whi = workpiece.points_m.min(0), workpiece.points_m.max(0)
        raise EmptyRegionError(f"area {spec.describe()}: only {int(mask.sum())} workpiece points inside; "
                               f"the workpiece spans {_fmt_mm(wlo)} .. {_fmt_mm(whi)}")
    return [Region(workpiece.subset(mask), spec.label)]


def select_edges(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """Edges: strong change of neighbouring normals, as ordered polylines (one region each)."""
    # start-up: select.edges imports scipy.sparse.csgraph (0.4 s), needed by the edges mode only
    from cadless.select.edges import edge_polylines_cached

    lines, n_edge = edge_polylines_cached(workpiece, spec.angle_rad, spec.radius_m, spec.min_length_m)
    if not lines:
        raise EmptyRegionError(f"area {spec.describe()}: no edge polyline of at least "
                               f"{spec.min_length_m * 1e3:.0f} mm ({n_edge} points where neighbouring normals "
                               f"differ by {math.degrees(spec.angle_rad):.0f} deg or more)")
    if spec.near_m is not None:
        lines = [_nearest_line(lines, np.asarray(spec.near_m), spec)]
    tree = KDTree(workpiece.points_m)
    regions = []
    for k, line in enumerate(lines):
        near = np.unique(np.concatenate(tree.query_ball_point(line, spec.radius_m)))
        regions.append(Region(workpiece.subset(near), f"{spec.label}[{k}]", line))
    return regions


def _nearest_line(lines: list[np.ndarray], near_m: np.ndarray, spec: AreaSpec) -> np.ndarray:
    """The edge polyline nearest a picked point (refused when the nearest is far from it)."""
    dist = [float(np.linalg.norm(line - near_m, axis=1).min()) for line in lines]
    k = int(np.argmin(dist))
    limit = max(0.010, 3 * spec.radius_m)
    if dist[k] > limit:
        raise EmptyRegionError(f"area {spec.describe()}: the nearest of {len(lines)} edge polylines is "
                               f"{dist[k] * 1e3:.1f} mm from near_mm (expected within {limit * 1e3:.0f} mm)")
    return lines[k]


def select_polygon(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """The points inside a drawn outline (a lasso), facing its way (:func:`drawn.polygon_mask`)."""
    mask = drawn.polygon_mask(workpiece.points_m, workpiece.normals, np.asarray(spec.points_m),
                              None if spec.normal is None else np.asarray(spec.normal), spec.normal_tolerance_rad)
    mask = _largest_piece(workpiece, mask)
    if mask.sum() < MIN_REGION_POINTS:
        raise EmptyRegionError(f"area {spec.describe()}: only {int(mask.sum())} workpiece points inside the outline "
                               f"facing its way (within {math.degrees(spec.normal_tolerance_rad):.0f} deg)")
    return [Region(workpiece.subset(mask), spec.label)]


def select_region(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """A region grown from a clicked seed (planar or smooth), or painted with a brush."""
    p, n = workpiece.points_m, workpiece.normals
    where = f"area {spec.describe()}"
    if spec.seed_m is None:
        mask = _largest_piece(workpiece, drawn.paint_mask(p, n, np.asarray(spec.points_m), spec.brush_radius_m,
                                                          spec.normal_tolerance_rad, where))
    elif spec.grow == "planar":
        cand, seed = drawn.grow_planar(p, n, np.asarray(spec.seed_m), spec.angle_rad, spec.plane_tolerance_m, where)
        idx = np.flatnonzero(cand)
        labels = cluster_labels(p[idx], CLUSTER_CELL_M)
        mask = np.zeros(len(p), bool)
        mask[idx[labels == labels[np.searchsorted(idx, seed)]]] = True
    else:
        mask = drawn.grow_smooth(p, n, np.asarray(spec.seed_m), spec.angle_rad, where=where)
    if mask.sum() < MIN_REGION_POINTS:
        raise EmptyRegionError(f"{where}: only {int(mask.sum())} points in the region")
    return [Region(workpiece.subset(mask), spec.label)]


def select_polyline(workpiece: PointSet, spec: AreaSpec) -> list[Region]:
    """A drawn polyline to follow: the densified line and the surface points along it."""
    line = drawn.polyline_on_surface(workpiece.points_m, np.asarray(spec.points_m), f"area {spec.describe()}")
    near = KDTree(workpiece.points_m).query_ball_point(line, spec.radius_m)
    idx = np.unique(np.concatenate([np.asarray(i, dtype=np.int64) for i in near]))
    return [Region(workpiece.subset(idx), spec.label, line)]
