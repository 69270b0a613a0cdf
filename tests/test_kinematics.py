"""Head kinematics from film against analytic trajectories (closed forms, synthetic.world truth)."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mdh_core.errors import MdhInputError
from mdh_core.crashlab.kinematics import (
    G0_M_S2,
    KINEMATICS_COLUMNS,
    axes_matrix,
    derivatives,
    kinematics_table,
    read_kinematics_csv,
    to_sae_frames,
    write_kinematics_csv,
)
from mdh_core.geometry.transforms import transform_from
from synthetic import fastcase as fc
from synthetic import world as sw


def _vec(tab, fmt):
    return np.column_stack([tab[fmt.format(a)] for a in "xyz"])


# ----------------------------------------------------------------------------- analytic motion
FS = 10000.0
F1, F2, FX = 7.0, 11.0, 5.0


def _motion(t):
    """Rz(alpha) Rx(beta) rotation, sinusoidal translation; analytic derivatives (rad, s, mm)."""
    w1, w2, wx = 2 * np.pi * F1, 2 * np.pi * F2, 2 * np.pi * FX
    al, ald, aldd = 0.6 * np.sin(w1 * t), 0.6 * w1 * np.cos(w1 * t), -0.6 * w1**2 * np.sin(w1 * t)
    be, bed = 0.4 * np.sin(w2 * t + 0.3), 0.4 * w2 * np.cos(w2 * t + 0.3)
    R = Rotation.from_rotvec(al[:, None] * [0, 0, 1.0]).as_matrix() @ Rotation.from_rotvec(be[:, None] * [1.0, 0, 0]).as_matrix()
    tr = np.column_stack([100 * np.sin(wx * t), 20e3 * t, -700 + 30 * np.cos(2 * np.pi * 9 * t)])
    trdd = np.column_stack([-100 * wx**2 * np.sin(wx * t), 0 * t, -30 * (2 * np.pi * 9) ** 2 * np.cos(2 * np.pi * 9 * t)])
    Rx = Rotation.from_rotvec(be[:, None] * [1.0, 0, 0]).as_matrix()
    w_head = np.einsum("fji,j->fi", Rx, [0, 0, 1.0]) * ald[:, None] + np.column_stack([bed, 0 * t, 0 * t])
    return R, tr, trdd, w_head, (al, ald, aldd)


def test_angular_velocity_matches_analytic_two_axis_rotation():
    t = np.arange(0, 0.2, 1 / FS)
    R, tr, _, w_head, _ = _motion(t)
    tab = kinematics_table(transform_from(R, tr), t * 1000, cfc=None)
    w = np.radians(_vec(tab, "w{}_head_deg_s"))
    scale = np.abs(w_head).max()
    assert np.abs(w - w_head).max() < 5e-5 * scale  # central differences at 10 kHz: O((w dt)^2)
    w_car = np.radians(_vec(tab, "w{}_car_deg_s"))
    np.testing.assert_allclose(w_car, np.einsum("fij,fj->fi", R, w_head), atol=5e-5 * scale)
    # filtered at CFC 180 the passband motion (< 20 Hz) is untouched away from the ends
    tabf = kinematics_table(transform_from(R, tr), t * 1000, cfc=180)
    wf = np.radians(_vec(tabf, "w{}_head_deg_s"))
    inner = slice(100, -100)  # 10 ms from each end
    assert np.abs(wf[inner] - w_head[inner]).max() < 1e-4 * scale


def test_point_acceleration_matches_rigid_body_formula():
    """Rotation about a fixed axis z: a = t'' + R (alpha'' z x p + alpha'^2 z x (z x p))."""
    t = np.arange(0, 0.2, 1 / FS)
    _, tr, trdd, _, (al, ald, aldd) = _motion(t)
    R = Rotation.from_rotvec(al[:, None] * [0, 0, 1.0]).as_matrix()
    p = np.array([60.0, -20.0, 90.0])
    z = np.array([0, 0, 1.0])
    a_head_mm = aldd[:, None] * np.cross(z, p) + (ald**2)[:, None] * np.cross(z, np.cross(z, p))
    a_car = (trdd + np.einsum("fij,fj->fi", R, a_head_mm)) / 1000.0
    tab = kinematics_table(transform_from(R, tr), t * 1000, point_head_mm=p, cfc=None)
    scale = np.abs(a_car).max()
    assert np.abs(_vec(tab, "a{}_car_m_s2") - a_car).max() < 2e-4 * scale
    a_head = np.einsum("fji,fj->fi", R, a_car)
    assert np.abs(_vec(tab, "a{}_head_m_s2") - a_head).max() < 2e-4 * scale
    np.testing.assert_allclose(_vec(tab, "a{}_car_g"), _vec(tab, "a{}_car_m_s2") / G0_M_S2)
    np.testing.assert_allclose(tab["a_res_m_s2"], np.linalg.norm(_vec(tab, "a{}_car_m_s2"), axis=1))
    # displacement from the first sample, position of the point
    p_car = np.einsum("fij,j->fi", R, p) + tr
    np.testing.assert_allclose(_vec(tab, "{}_car_mm"), p_car, atol=1e-9)
    np.testing.assert_allclose(_vec(tab, "d{}_car_mm"), p_car - p_car[0], atol=1e-9)


def test_derivatives_are_second_order():
    errs = []
    for fs in (2000.0, 4000.0):
        t = np.arange(0, 0.1, 1 / fs)
        x = np.sin(2 * np.pi * 30 * t)
        d1, d2 = derivatives(x, 1 / fs)
        w = 2 * np.pi * 30
        errs.append((np.abs(d1 - w * np.cos(w * t)).max() / w, np.abs(d2 + w * w * np.sin(w * t)).max() / w**2))
    for k in range(2):
        assert errs[0][k] / errs[1][k] > 3.5  # at least second order: halving dt divides the error by >= 4
    q = np.arange(10.0) ** 2
    d1, d2 = derivatives(q, 1.0)
    np.testing.assert_allclose(d1, 2 * np.arange(10.0), atol=1e-12)
    np.testing.assert_allclose(d2, 2.0, atol=1e-12)


# ----------------------------------------------------------------------------- synthetic case
# analytic acceleration of the closed-form trajectory (second derivative, in synthetic.world)
_synth_acc_truth = sw.head_acceleration_truth_m_s2


def _synth_w_truth(frames, n, fps, h=1e-4):
    """Head-frame angular velocity (rad/s) of the closed form by 4th-order central differences in u."""
    u = np.asarray(frames, dtype=float) / (n - 1)
    R = lambda uu: Rotation.from_euler("ZYX", sw.head_motion(uu)[1], degrees=True)  # noqa: E731
    r0 = R(u)
    d = [(r0.inv() * R(u + k * h)).as_rotvec() for k in (-2, -1, 1, 2)]
    dr_du = (d[0] - 8 * d[1] + 8 * d[2] - d[3]) / (12 * h)
    return dr_du * fps / (n - 1)


def test_synthetic_case_truth_poses_cfc180_vs_analytic():
    n, fps = 200, 1000.0
    fr = np.arange(n)
    tab = kinematics_table(sw.head_pose_truth(fr, n), fr * 1000 / fps, fr, cfc=180)
    a = _vec(tab, "a{}_car_m_s2")
    a_true = _synth_acc_truth(fr, n, fps)
    err_g = np.linalg.norm(a - a_true, axis=1) / G0_M_S2
    peak_true = np.linalg.norm(a_true, axis=1).max() / G0_M_S2
    peak_film = tab["a_res_g"].max()
    # figures reported in docs/crashlab.md: rms 0.58 g, p95 0.32 g, max 6.9 g (at the closed form's
    # acceleration jumps), peak 16.35 g vs 16.03 g
    assert np.sqrt(np.mean(err_g**2)) < 0.7
    assert np.percentile(err_g, 95) < 0.5
    assert abs(peak_film - peak_true) < 0.05 * peak_true
    # away from the jumps of the closed-form acceleration (window ends) the error is small
    u = fr / (n - 1)
    edges = np.r_[sw.LUNGE_WINDOW, sw.PITCH_WINDOW, sw.SIDE_WINDOW]
    far = np.min(np.abs(u[:, None] - edges[None, :]), axis=1) * (n - 1) / fps * 1000 > 4.0  # > 4 ms
    assert err_g[far].max() < 0.3
    w_true = _synth_w_truth(fr, n, fps)
    w = np.radians(_vec(tab, "w{}_head_deg_s"))
    assert np.abs(w - w_true)[5:-5].max() < 0.02 * np.abs(w_true).max()


def test_synthetic_case_solved_poses_noise_figures(tmp_path):
    """Film-derived (solved from noisy tracks) head CG acceleration against the analytic one."""
    from mdh_core.io.case import load_case
    from mdh_core.solve.solver import solve_case
    from mdh_core.io.tables import read_tracks

    n, fps = 200, 1000.0
    case_path = fc.make_case(fc.SynthSpec(n_frames=n, fps=fps), tmp_path / "case")
    res = solve_case(load_case(case_path), read_tracks(tmp_path / "case" / "tracks.csv"))
    head = next(b for b in res.bodies if b.name == "head")
    a_true = _synth_acc_truth(head.frame, n, fps)
    rms = {}
    for cfc in (60, 180):
        tab = kinematics_table(head.T_car_from_body, head.time_ms, head.frame, cfc=cfc)
        err = np.linalg.norm(_vec(tab, "a{}_car_m_s2") - a_true, axis=1) / G0_M_S2
        rms[cfc] = float(np.sqrt(np.mean(err**2)))
    # docs/crashlab.md: 1000 fps, 0.08 px noise: rms 3.6 g at CFC 60, 36 g at CFC 180 (noise-dominated)
    assert rms[60] < 5.0
    assert rms[180] > 3 * rms[60]  # the documented limitation: CFC 180 passes the tracking noise


def test_axes_and_sae_frames():
    np.testing.assert_array_equal(axes_matrix("x,-y,-z"), np.diag([1.0, -1, -1]))
    np.testing.assert_array_equal(axes_matrix("x,y,z"), np.eye(3))
    R = axes_matrix("-y,x,z")  # lab x to the right... SAE x = -lab y
    assert np.allclose(R @ [0, -1, 0], [1, 0, 0])
    with pytest.raises(MdhInputError, match="reflection"):
        axes_matrix("x,y,-z")
    with pytest.raises(MdhInputError, match="exactly once"):
        axes_matrix("x,x,z")
    with pytest.raises(MdhInputError):
        axes_matrix("x,y")
    # a lab frame x forward, y left, z up: a head 700 mm up in the lab is at z = -700 in SAE
    T_lab = transform_from(np.eye(3), [10.0, 5.0, 700.0])
    T = to_sae_frames(T_lab, car_axes="x,-y,-z", head_axes="x,-y,-z")
    np.testing.assert_allclose(T[:3, 3], [10.0, -5.0, -700.0])
    np.testing.assert_allclose(T[:3, :3], np.eye(3), atol=1e-15)


def test_csv_round_trip_and_gaps(tmp_path):
    n, fps = 120, 1000.0
    fr = np.r_[np.arange(0, 60), np.arange(62, 120)]
    T = sw.head_pose_truth(fr, n)
    tab = kinematics_table(T, fr * 1000 / fps, fr, cfc=60)
    assert list(tab) == list(KINEMATICS_COLUMNS)
    whole = kinematics_table(T[:60], fr[:60] * 1000 / fps, fr[:60], cfc=60)
    np.testing.assert_allclose(tab["ax_car_m_s2"][:60], whole["ax_car_m_s2"], atol=1e-12)
    p = tmp_path / "kinematics_cfc60.csv"
    write_kinematics_csv(p, tab)
    back = read_kinematics_csv(p)
    np.testing.assert_array_equal(back["frame"], fr)
    for c in ("ax_head_g", "wz_car_deg_s", "d_res_mm", "cfc_hz"):
        np.testing.assert_allclose(back[c], tab[c], rtol=1e-15)
    with pytest.raises(MdhInputError, match="at least"):
        kinematics_table(T[:3], fr[:3] * 1.0, cfc=None)
    with pytest.raises(MdhInputError, match="sampling rate"):
        kinematics_table(T, fr * 1000 / fps, fr, cfc=1000)
    assert math.isnan(kinematics_table(T, fr * 1.0, fr, cfc=None)["cfc_hz"][0])
