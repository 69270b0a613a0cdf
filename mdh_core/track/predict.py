"""Prediction of a target's position: its own motion, its neighbours' motion, the neighbour gate.

A steadily tracked target is predicted from its last measured positions
(:func:`predict_position`: constant velocity, or constant acceleration). Targets on one rigid
body move together, so a target without a velocity of its own -- just seeded (a handover
target seeded mid-sequence at peak head speed), or lost -- is predicted from its neighbours:
the targets of the same owner (car or body; all targets of the camera when unknown) that were
measured in its *anchor frame* (its last measurement; for a seed, only targets tracked before
it, :func:`neighbour_anchor`). Of those, the :data:`NEIGHBOUR_COUNT` nearest ones that are
already measured in the current frame give a least-squares 2-D similarity
(:func:`fit_similarity`: rotation, scale, shift) from their anchor-frame to their current
positions; it maps the target's anchor position to the prediction
(:func:`neighbour_prediction`) and its last local affine to the starting guess
(:func:`rotate_affine`). One neighbour gives a shift. On the synthetic crash cases (head up to
9 px/frame, 1 px/frame^2) this predicts a target 10 frames after its last measurement to
<= 2.5 px (median 0.5 px), where coasting is off by up to 57 px (median 23 px).

The same similarity gates doubtful measurements (:func:`passes_neighbour_gate`: no false
locks).

Histories ``hist`` are lists of the last (up to 3) measurements ``(frame, u_px, v_px)`` of a
target, oldest first; ``hists`` one such list per target.
"""

from __future__ import annotations

import numpy as np

#: A fitted similarity whose scale lies outside this range (dimensionless) is implausible for a
#: rigid body between two frames a few ms apart (neighbours nearly coincident or mis-measured):
#: the mean shift of the neighbours is used instead.
NEIGHBOUR_SCALE_RANGE = (0.7, 1.4)
#: Neighbour prediction: at most this many neighbours (the nearest in the anchor frame that are
#: measured in the current frame) define the similarity; 0 switches it off. 3 was the best of
#: 1-6 on the synthetic crash cases (2-3: max error 2.5 px 10 frames on; an affine from 3 points
#: is unstable when they are nearly collinear, up to 1e5 px; translation only: up to 13 px).
NEIGHBOUR_COUNT = 3
#: ... chosen among this many nearest targets measured in the anchor frame.
NEIGHBOUR_CANDIDATES = 8

#: Neighbour gate: a measurement of a lost, just seeded or re-acquired target, or one from a
#: retry or a widened search, is rejected (no row: a false lock) when
#: at least NEIGHBOUR_GATE_MIN neighbours of the same owner are measured in this frame and in the
#: target's last frame, and the position they predict (their similarity) lies farther than
#: NEIGHBOUR_GATE_PX + NEIGHBOUR_GATE_PER_FRAME_PX * (frames since the last measurement - 1)
#: from it, px. On the exact tracks of the compressed crash (18 px/frame) that prediction is off
#: by at most 0.59 px one frame on, 1.7 px three frames on, 4.3 px ten frames on; another
#: target's pattern lies at least two card radii (~10 px) away.
NEIGHBOUR_GATE_MIN = 2
NEIGHBOUR_GATE_PX = 1.5
NEIGHBOUR_GATE_PER_FRAME_PX = 0.5
#: ... plus this fraction of the neighbours' displacement since the anchor frame (the
#: similarity does not model perspective and out-of-plane rotation: on the 10-frame compressed
#: crash, head at 74 px/frame, the exact tracks' prediction is off by up to 2.1 px, 2.8 %).
NEIGHBOUR_GATE_MOTION_FRACTION = 0.04


def predict_position(hist, frame, coast_frames, acceleration):
    """A target's predicted position from its own last measurements.

    Constant velocity from the last two measurements (over a gap: the mean velocity over it);
    with ``acceleration``, when the last three measurements are in consecutive frames and
    ``frame`` is the next one, the quadratic through them. A lost target keeps moving for
    ``coast_frames`` frames after its last measurement, then holds.

    Parameters
    ----------
    hist : list of (int, float, float)
        The target's last (1-3) measurements ``(frame, u_px, v_px)``, oldest first.
    frame : int
        The frame to predict.
    coast_frames : int
        Frames the prediction keeps moving after the last measurement.
    acceleration : bool
        Constant acceleration instead of constant velocity where possible.

    Returns
    -------
    (float, float)
        ``(u, v)`` at ``frame``, px; the last position for a single measurement.
    """
    f1, u1, v1 = hist[-1]
    if len(hist) == 1:
        return u1, v1
    f0, u0, v0 = hist[-2]
    dt = min(frame - f1, coast_frames)
    if acceleration and len(hist) == 3 and frame == f1 + 1 and f1 - f0 == 1 and hist[0][0] == f0 - 1:
        fm, um, vm = hist[0]
        return 3.0 * u1 - 3.0 * u0 + um, 3.0 * v1 - 3.0 * v0 + vm   # quadratic through 3 frames
    k = dt / (f1 - f0)
    return u1 + k * (u1 - u0), v1 + k * (v1 - v0)


def fit_similarity(src_px, dst_px):
    """Least-squares 2-D similarity ``z -> a z + b`` mapping points ``src_px`` onto ``dst_px``.

    Closed form in complex numbers (Umeyama without reflection), hand-written because it runs for
    every lost target in every frame: for 3 points it costs 10 us, against 24 us for
    ``numpy.linalg.lstsq`` (arrays built per call) and 14 us for ``cv2.estimateAffinePartial2D``
    (robust LMEDS/RANSAC, which 1-3 points cannot use; measured), and it takes 1 point (shift).

    Parameters
    ----------
    src_px, dst_px : sequence of (float, float), length n >= 1
        Corresponding image points, px (e.g. neighbours in the anchor and current frame).

    Returns
    -------
    a : complex
        Rotation and scale (``|a|`` scale, ``arg a`` rotation, image axes u right, v down).
        1 (a pure shift) for one point, coincident points, or a scale outside
        :data:`NEIGHBOUR_SCALE_RANGE`.
    b : complex
        Shift, px (``u + 1j v``).
    """
    n = len(src_px)
    p = [complex(u, v) for u, v in src_px]
    q = [complex(u, v) for u, v in dst_px]
    pc, qc = sum(p) / n, sum(q) / n
    a = 1.0 + 0.0j
    if n >= 2:
        num = sum((pi - pc).conjugate() * (qi - qc) for pi, qi in zip(p, q))
        den = sum(abs(pi - pc) ** 2 for pi in p)
        if den > 1e-6:
            a = num / den
            if not NEIGHBOUR_SCALE_RANGE[0] <= abs(a) <= NEIGHBOUR_SCALE_RANGE[1]:
                a = 1.0 + 0.0j
    return a, qc - a * pc


def neighbour_anchor(k, hists, owners, starts, candidates):
    """Neighbours of target ``k`` in its anchor frame (its last measurement).

    Parameters
    ----------
    k : int
        Index of the target in ``hists``, ``owners``, ``starts``.
    hists : list of list of (int, float, float)
        Every target's last measurements ``(frame, u_px, v_px)``, oldest first.
    owners : sequence of str or None
        Every target's owner (``"car"``, a body name, or None: unknown).
    starts : sequence of int
        Every target's seed frame.
    candidates : iterable of int
        Indices of the targets that may be neighbours (the camera's active targets).

    Returns
    -------
    fa : int
        The anchor frame (``k``'s last measurement).
    neighbours : list of (int, float, float)
        ``(j, u_j, v_j)``: up to :data:`NEIGHBOUR_CANDIDATES` other targets of the same owner
        measured in frame ``fa`` and their positions there, px, nearest first (for a target
        seeded in ``fa`` only those seeded before ``fa``: already tracked).
    """
    fa, ua, va = hists[k][-1]
    seeded_now = starts[k] == fa
    found = []
    for j in candidates:
        if j == k or owners[j] != owners[k] or (seeded_now and starts[j] >= fa):
            continue
        for f, u, v in hists[j]:
            if f == fa:
                found.append(((u - ua) ** 2 + (v - va) ** 2, j, u, v))
                break
    found.sort()
    return fa, [(j, u, v) for _, j, u, v in found[:NEIGHBOUR_CANDIDATES]]


def _neighbour_fit(anchor, hists, frame):
    """Similarity ``(a, b, n)`` (:func:`fit_similarity`) from the anchor-frame to the ``frame``
    positions of the :data:`NEIGHBOUR_COUNT` nearest neighbours measured in ``frame`` (``n`` of
    them), or None without any."""
    src, dst = [], []
    for j, u, v in anchor[1]:
        fj, uj, vj = hists[j][-1]
        if fj == frame:
            src.append((u, v))
            dst.append((uj, vj))
            if len(src) == NEIGHBOUR_COUNT:
                break
    if not src:
        return None
    a, b = fit_similarity(src, dst)
    return a, b, len(src)


def neighbour_prediction(anchor, hists, frame, uv_anchor_px):
    """A target's position at ``frame`` predicted from its neighbours.

    Parameters
    ----------
    anchor : tuple
        ``(anchor frame, neighbours, ...)``, as :func:`neighbour_anchor` returns.
    hists : list of list of (int, float, float)
        Every target's last measurements ``(frame, u_px, v_px)``.
    frame : int
        The frame to predict (the neighbours measured in it are used).
    uv_anchor_px : (float, float)
        The target's position in the anchor frame, px.

    Returns
    -------
    (u, v, a) or None
        The anchor position mapped through the similarity (:func:`fit_similarity`) fitted to
        the :data:`NEIGHBOUR_COUNT` nearest neighbours measured in ``frame``, px, and its
        complex rotation and scale ``a``; None when no neighbour is measured in ``frame``.
    """
    fit = _neighbour_fit(anchor, hists, frame)
    if fit is None:
        return None
    a, b, _ = fit
    z = a * complex(*uv_anchor_px) + b
    return z.real, z.imag, a


def no_velocity(hist):
    """Whether a target has no velocity of its own to predict from.

    Parameters
    ----------
    hist : list of (int, float, float)
        The target's last measurements ``(frame, u_px, v_px)``, oldest first.

    Returns
    -------
    bool
        True when its last two measurements are not in consecutive frames (just seeded, or
        re-acquired after a gap: the mean velocity over the gap is no prediction).
    """
    return len(hist) == 1 or hist[-2][0] != hist[-1][0] - 1


def rotate_affine(a, affine):
    """A target's local affine turned and scaled with its neighbours.

    Parameters
    ----------
    a : complex
        Rotation and scale of a similarity (:func:`fit_similarity`).
    affine : ndarray, shape (2, 2), or None
        Local affine, image px per template px.

    Returns
    -------
    ndarray, shape (2, 2), or None
        ``S @ affine`` with ``S`` the 2x2 matrix of ``a``; None stays None, and ``a == 1``
        returns ``affine`` itself.
    """
    if affine is None or a == 1:
        return affine
    s = np.array([[a.real, -a.imag], [a.imag, a.real]])
    return s @ affine


def neighbour_gate_judges(anchor, hists, frame):
    """Whether enough neighbours are measured for :func:`passes_neighbour_gate` to judge.

    Parameters
    ----------
    anchor : tuple
        ``(anchor frame, neighbours, ...)`` from :func:`neighbour_anchor`.
    hists : list of list of (int, float, float)
        Every target's last measurements ``(frame, u_px, v_px)``.
    frame : int
        The current frame.

    Returns
    -------
    bool
        True when at least :data:`NEIGHBOUR_GATE_MIN` neighbours are measured in ``frame`` and
        in the anchor frame (else the gate passes every measurement).
    """
    fit = _neighbour_fit(anchor, hists, frame)
    return fit is not None and fit[2] >= NEIGHBOUR_GATE_MIN


def passes_neighbour_gate(anchor, hists, frame, uv_last_px, uv_px):
    """Whether a measurement agrees with the position the target's neighbours predict.

    A measurement of a lost, just seeded or re-acquired target, or one from a retry or a
    widened search, is a false lock when at least :data:`NEIGHBOUR_GATE_MIN` neighbours are
    measured in ``frame`` and in the anchor frame, and their similarity maps the target's last
    position farther than ``NEIGHBOUR_GATE_PX + NEIGHBOUR_GATE_PER_FRAME_PX * (frames since the
    anchor - 1) + NEIGHBOUR_GATE_MOTION_FRACTION * (the predicted displacement)`` from it.

    Parameters
    ----------
    anchor : tuple
        ``(anchor frame, neighbours, ...)`` from :func:`neighbour_anchor`.
    hists : list of list of (int, float, float)
        Every target's last measurements ``(frame, u_px, v_px)``.
    frame : int
        The current frame.
    uv_last_px : (float, float)
        The target's last measured position (in the anchor frame), px.
    uv_px : (float, float)
        The measurement in ``frame``, px.

    Returns
    -------
    bool
        True also when too few neighbours are measured to judge.
    """
    fit = _neighbour_fit(anchor, hists, frame)
    if fit is None or fit[2] < NEIGHBOUR_GATE_MIN:
        return True
    z0 = complex(*uv_last_px)
    z = fit[0] * z0 + fit[1]
    gate = (NEIGHBOUR_GATE_PX + NEIGHBOUR_GATE_PER_FRAME_PX * (frame - anchor[0] - 1)
            + NEIGHBOUR_GATE_MOTION_FRACTION * abs(z - z0))
    return abs(z - complex(*uv_px)) <= gate
