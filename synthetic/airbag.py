"""A driver airbag as a deforming fabric-like mesh (numpy, mm, ms; no bpy).

One closed mesh (a UV sphere's topology, fixed, so the renderer can key it per frame as shape
keys and Cycles blurs its deformation), whose vertices at time ``t`` are
:func:`airbag_vertices`: in the bag frame (origin at the steering-wheel hub ``mount_car_mm``,
``w`` along ``axis_car`` towards the driver, ``u``, ``v`` across) a pillow

    p = (R(s) a(d) d_u, R(s) a(d) d_v, w_c(s) + H(s) b(d) d_w) + fabric(d, s)

for unit sphere directions ``d``, with the deployment ``s = ramp((t - start_ms) / inflate_ms)``
(0 -> 1, :func:`synthetic.world.ramp`): the bag punches out along ``w`` first (its front reaches
the full ``depth_mm`` by ``s = 0.5``), then unfolds to ``radius_mm``; ``a``, ``b`` flatten the
sphere into a pillow; ``fabric`` adds folds whose amplitude falls from ``FOLD_MM`` (packed) to
``WRINKLE_MM`` (taut), four tether dimples on the front panel and the pinch of the seam that
joins front and back panels. After ``VENT_AFTER_MS`` past full inflation the bag vents (its
thickness falls by ``vent`` over ``VENT_MS``).

The head dents it: every vertex inside the head surface plus ``FABRIC_GAP_MM`` (the body's
radial surface function at its pose at that time) is pushed radially out onto it, so the bag
wraps the face instead of passing through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

from synthetic.world import WHEEL_CENTRE_CAR_MM, ramp, unit, wheel_axis_car

__all__ = ["AirbagGeometry", "airbag_template", "airbag_vertices", "deployment"]

#: UV-sphere resolution of the bag (rings, segments): 8,066 vertices.
AIRBAG_COUNT = (64, 128)
#: Fold amplitude packed, wrinkle amplitude taut (mm).
FOLD_MM, WRINKLE_MM = 16.0, 2.0
#: Tether dimple depth on the front panel at full inflation (mm) and the seam pinch (mm).
TETHER_MM, SEAM_MM = 18.0, 7.0
#: Gap kept between the fabric and the head it wraps (mm).
FABRIC_GAP_MM = 3.0
#: The bag starts venting this long after full inflation, over VENT_MS (ms).
VENT_AFTER_MS, VENT_MS = 6.0, 20.0
#: Folded size inside the hub before deployment (radius, half-thickness, mm).
PACKED_MM = (30.0, 10.0)
#: The back panel sits this far in front of the hub centre along the axis (mm).
BACK_OFFSET_MM = 22.0


@dataclass(frozen=True)
class AirbagGeometry:
    """Where and how the bag deploys (car frame, mm, ms)."""

    start_ms: float = 8.0
    inflate_ms: float = 22.0
    radius_mm: float = 320.0
    depth_mm: float = 280.0
    vent: float = 0.15
    mount_car_mm: tuple = WHEEL_CENTRE_CAR_MM
    axis_car: tuple = tuple(wheel_axis_car())
    seed: int = 0


def airbag_template():
    """Unit-sphere directions (V, 3) and faces (M, 3) of the bag mesh (watertight)."""
    s = trimesh.creation.uv_sphere(radius=1.0, count=list(AIRBAG_COUNT))
    return unit(np.asarray(s.vertices)), np.asarray(s.faces)


def deployment(t_ms, g):
    """Deployment ``s`` in [0, 1] at times ``t_ms`` (array)."""
    return ramp((np.asarray(t_ms, float) - g.start_ms) / g.inflate_ms, 0.0, 1.0)


def _frame(g):
    w = unit(g.axis_car)
    u = unit(np.cross([0.0, 1.0, 0.0], w))
    v = np.cross(w, u)
    return np.column_stack([u, v, w]), np.asarray(g.mount_car_mm, float)


def airbag_vertices(t_ms, g, dirs, dent=None):
    """Bag vertices in ``car`` at one time.

    Parameters
    ----------
    t_ms : float
    g : AirbagGeometry
    dirs : ndarray, shape (V, 3)
        From :func:`airbag_template`.
    dent : (T_car_from_head (4, 4), radius_fn) or None
        The head's pose at ``t_ms`` and its radial surface function (unit directions (N, 3) in
        ``head`` -> mm); vertices inside are pushed out onto it.

    Returns
    -------
    ndarray, shape (V, 3)
    """
    s = float(deployment(t_ms, g))
    du, dv, dw = dirs[:, 0], dirs[:, 1], dirs[:, 2]
    rho = np.sqrt(du * du + dv * dv)
    theta = np.arctan2(dv, du)
    front = PACKED_MM[1] + (g.depth_mm - PACKED_MM[1]) * float(ramp(s, 0.0, 0.5))
    radius = PACKED_MM[0] + (g.radius_mm - PACKED_MM[0]) * float(ramp(s, 0.15, 1.0))
    back = BACK_OFFSET_MM * float(ramp(s, 0.0, 0.2))
    t_vent = (t_ms - g.start_ms - g.inflate_ms - VENT_AFTER_MS) / VENT_MS
    front = back + (front - back) * (1.0 - g.vent * float(ramp(t_vent, 0.0, 1.0)))
    wc, H = 0.5 * (front + back), 0.5 * (front - back)
    # pillow: flatter panels, rounded rim (superellipsoid-like exponents)
    a = np.power(np.maximum(rho, 1e-12), 0.75) / np.maximum(rho, 1e-12)
    b = np.power(np.abs(dw), 0.8) / np.maximum(np.abs(dw), 1e-12)
    p = np.column_stack([radius * a * du, radius * a * dv, wc + H * b * dw])
    n = unit(np.column_stack([du / max(radius, 1.0), dv / max(radius, 1.0), dw / max(H, 1.0)]))
    rng = np.random.default_rng([g.seed, 9])
    ph = rng.uniform(0, 2 * np.pi, 6)
    amp = WRINKLE_MM + (FOLD_MM - WRINKLE_MM) * (1.0 - s) ** 1.5
    folds = (np.sin(7 * theta + ph[0]) * np.sin(5 * np.pi * rho + ph[1])
             + 0.6 * np.sin(13 * theta + 3.0 * dw + ph[2]) * np.cos(9 * np.pi * rho + ph[3])
             + 0.4 * np.sin(23 * theta + ph[4] + 6 * rho) * np.sin(4 * np.pi * dw + ph[5]))
    disp = amp * folds
    # tethers: four dimples on the front panel (dw > 0) at rho ~ 0.45
    for k in range(4):
        ang = ph[0] + k * np.pi / 2
        d2 = (du - 0.45 * math.cos(ang)) ** 2 + (dv - 0.45 * math.sin(ang)) ** 2
        disp -= np.where(dw > 0, TETHER_MM * s * np.exp(-d2 / (2 * 0.08**2)), 0.0)
    disp -= SEAM_MM * s * np.exp(-(dw / 0.06) ** 2)           # the seam between the panels
    p = p + disp[:, None] * n
    R, c = _frame(g)
    P = p @ R.T + c
    if dent is not None:
        T, radius_fn = dent
        q = (P - T[:3, 3]) @ T[:3, :3]                          # head frame
        r = np.linalg.norm(q, axis=1)
        r_surf = radius_fn(q / np.maximum(r, 1e-9)[:, None]) + FABRIC_GAP_MM
        inside = r < r_surf
        q[inside] *= (r_surf[inside] / np.maximum(r[inside], 1e-9))[:, None]
        P = np.where(inside[:, None], q @ T[:3, :3].T + T[:3, 3], P)
    return P
