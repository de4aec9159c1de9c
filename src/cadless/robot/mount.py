"""Where the camera sits relative to the tool: whether the cell can work a surface at all.

A camera on the flange beside the tool (an eye-in-hand D415 on a bracket) must stay behind
the tool's tip: on a flat face the pad touches the surface at the TCP, so any part of the
camera housing that reaches the TCP's plane meets the surface first, whatever the tool's
rotation about its axis. The collision check (:mod:`cadless.robot.collision`) finds that
as a collision of the camera during the contact pass; this module says *why* in terms of
the cell (how far the housing reaches past the TCP along tool z, how far it is from the
tool's axis), for the error message of a refused job, and lets the simulator draw only
mounts a real cell could work with (:func:`workable_mount`).

The housing is the sphere model of :mod:`cadless.robot.cellmodel` (the D415's 99 x 23 x
20 mm box in the camera frame, the front glass at z = 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cadless.geometry import check_transform, invert_transform

__all__ = ["MOUNT_MARGIN_M", "MountGeometry", "camera_housing_spheres", "mount_geometry", "mount_hint",
           "workable_mount"]

#: Camera housing (Intel RealSense D415: 99 x 23 x 20 mm) half sizes, camera optical frame:
#: the long side along x, the front glass at z = 0 and the body behind it.
CAMERA_HALF_SIZE_M = (0.0495, 0.0115, 0.010)

#: How far behind the TCP's plane (along tool z) the simulator keeps the camera housing:
#: twice the default clearance of non-contact moves (10 mm), so that the camera clears a
#: flat face with the pad on it by what the approach and retract moves need, and as much
#: again for curved or tilted faces under the pad.
MOUNT_MARGIN_M = 0.020


def camera_housing_spheres(cam2flange: np.ndarray) -> tuple[np.ndarray, float]:
    """Spheres that cover the camera housing, in the flange frame.

    Parameters
    ----------
    cam2flange : (4, 4) float64
        Hand-eye calibration (camera optical frame -> flange frame).

    Returns
    -------
    centres_m : (K, 3) float64, metres, flange frame
        Sphere centres along the housing's long side, at its middle depth.
    radius_m : float, metres
        Their common radius (half the housing's cross-section diagonal).
    """
    cam = check_transform(cam2flange, "cam2flange")
    hx, hy, hz = CAMERA_HALF_SIZE_M
    xs = np.linspace(-hx + hy, hx - hy, max(2, int(math.ceil((2 * hx - 2 * hy) / hy)) + 1))
    c_cam = np.stack([xs, np.zeros_like(xs), np.full_like(xs, -hz)], axis=1)
    return c_cam @ cam[:3, :3].T + cam[:3, 3], float(math.hypot(hy, hz))


@dataclass(frozen=True)
class MountGeometry:
    """The camera housing seen from the TCP (tool frame: z along the tool, into the surface).

    Attributes
    ----------
    past_tcp_m : float, metres
        How far the housing's lowest point lies beyond the TCP's plane along tool z
        (negative: behind it, towards the flange). At or above ``-clearance`` the camera
        meets a flat face the pad touches.
    off_axis_m : float, metres
        Distance of the housing's lowest sphere centre from the tool axis (sideways).
    """

    past_tcp_m: float
    off_axis_m: float


def mount_geometry(cam2flange: np.ndarray, tcp2flange: np.ndarray) -> MountGeometry:
    """:class:`MountGeometry` of a camera mount and a TCP (both in the flange frame)."""
    centres, radius = camera_housing_spheres(cam2flange)
    flange2tcp = invert_transform(check_transform(tcp2flange, "tcp2flange"))
    c = centres @ flange2tcp[:3, :3].T + flange2tcp[:3, 3]
    low = int(np.argmax(c[:, 2]))
    return MountGeometry(float(c[low, 2] + radius), float(math.hypot(c[low, 0], c[low, 1])))


def mount_hint(cam2flange: np.ndarray | None, tcp2flange: np.ndarray, clearance_m: float = 0.0) -> str:
    """One clause explaining a camera collision by the mount, or ``""`` when the mount does not.

    Parameters
    ----------
    cam2flange : (4, 4) float64 or None
    tcp2flange : (4, 4) float64
    clearance_m : float, metres
        The clearance the camera needs from the surface.
    """
    if cam2flange is None:
        return ""
    g = mount_geometry(cam2flange, tcp2flange)
    if g.past_tcp_m < -clearance_m:
        return ""
    tcp_mm = float(np.linalg.norm(np.asarray(tcp2flange, float)[:3, 3])) * 1e3
    where = "beyond" if g.past_tcp_m > 0 else "within"
    return (f"the camera housing reaches {abs(g.past_tcp_m) * 1e3:.0f} mm {where} the TCP's plane along tool z "
            f"({g.off_axis_m * 1e3:.0f} mm beside the tool axis; TCP {tcp_mm:.0f} mm from the flange), so it meets "
            "any face the pad touches: a longer tool (job tool.tcp_mm) or a camera mounted farther back is needed")


def workable_mount(cam2flange: np.ndarray, tcp2flange: np.ndarray, margin_m: float = MOUNT_MARGIN_M) -> np.ndarray:
    """``cam2flange`` moved back along the tool axis until the housing is ``margin_m`` behind the TCP.

    A mount that already is keeps its value exactly; otherwise only the translation along
    tool z changes (the camera's orientation and its sideways offset stay).

    Returns
    -------
    (4, 4) float64
    """
    m = check_transform(cam2flange, "cam2flange").copy()
    g = mount_geometry(m, tcp2flange)
    excess = g.past_tcp_m + margin_m
    if excess <= 0:
        return m
    tool_z = check_transform(tcp2flange, "tcp2flange")[:3, 2]
    m[:3, 3] -= excess * tool_z
    return m
