"""ISO-MME export read back by an independent parser (and pyisomme when installed); mdh compare."""

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from mdh_core.crashlab.cfc import cfc_filter
from mdh_core.errors import MdhInputError
from mdh_core.crashlab.isomme import (
    IsoChannel,
    align_by_xcorr,
    channel_code,
    distance_channels,
    export_isomme,
    filter_class_letter,
    kinematics_channels,
    read_isomme_channels,
    to_m_s2,
)
from mdh_core.cli.compare import add_compare_parser
from mdh_core.crashlab.kinematics import G0_M_S2, kinematics_table
from mdh_core.io.tables import DistanceRows
from synthetic import world as sw


def _independent_parse(test_dir):
    """Parse an ISO-MME folder from the RED A layout alone: 28-character names, ':' in column 29."""
    test_dir = Path(test_dir)
    (mme,) = list(test_dir.glob("*.mme"))
    stem = mme.stem
    chn_lines = (test_dir / "Channel" / f"{stem}.chn").read_text(encoding="utf-8").splitlines()
    chn = {ln[:28].strip(): ln[29:] for ln in chn_lines}
    n = int(chn["Number of channels"])
    out = {}
    for i in range(1, n + 1):
        code = chn[f"Name of channel {i:03d}"].split(" / ")[0]
        lines = (test_dir / "Channel" / f"{stem}.{i:03d}").read_text(encoding="utf-8").splitlines()
        head = {ln[:28].strip(): ln[29:] for ln in lines if len(ln) > 28 and ln[28] == ":"}
        data = [ln for ln in lines if not (len(ln) > 28 and ln[28] == ":")]
        vals = np.array([np.nan if v == "NOVALUE" else float(v) for v in data])
        out[code] = (head, vals)
    return {ln[:28].strip(): ln[29:] for ln in mme.read_text(encoding="utf-8").splitlines()}, out


def _kin_table(cfc=180, n=120):
    fr = np.r_[np.arange(0, 50), np.arange(53, n)]
    return kinematics_table(sw.head_pose_truth(fr, n), fr * 1.0, fr, cfc=cfc)


def test_codes_and_filter_letters():
    assert channel_code("HEAD", "AC", "X", "A", dummy="H3", fine1="00") == "11HEAD0000H3ACXA"
    assert filter_class_letter(180, film=False) == "C"
    assert filter_class_letter(1000, film=False) == "A"
    assert filter_class_letter(600, film=False) == "B"
    assert filter_class_letter(60, film=False) == "D"
    assert filter_class_letter(100, film=False) == "S"
    assert filter_class_letter(None, film=False) == "0"
    assert filter_class_letter(180) == "V"
    for bad in (("HEA", "AC", "X", "A"), ("HEAD", "ac", "X", "A"), ("HEAD", "AC", "XX", "A")):
        with pytest.raises(MdhInputError, match="ISO-MME channel code"):
            channel_code(*bad)


def test_export_read_back_independent_parser(tmp_path):
    tab = _kin_table()
    chans = kinematics_channels(tab, dummy="H3")
    rows = DistanceRows(np.arange(10), np.arange(10.0), np.full(10, "head", object),
                        np.array(["steering_wheel"] * 5 + ["roof"] * 5, dtype=object),
                        np.r_[np.linspace(80, 40, 5), np.linspace(200, 150, 5)], np.zeros((10, 3)), np.zeros((10, 3)))
    chans += distance_channels(rows, fps=1000.0, dummy="H3")
    test_dir = export_isomme(tmp_path, "MDH001", chans, timestamp="2026-01-01 00:00:00")
    mme, got = _independent_parse(test_dir)
    assert mme["Data format edition number"] == "1.6"
    assert len(got) == len(chans) == 4 * 3 + 2 + 2
    expect_units = {"DS": "m", "VD": "m/s", "AC": "m/(s*s)", "AV": "rad/s", "DC": "m"}
    for ch in chans:
        head, vals = got[ch.code]
        assert head["Channel code"] == ch.code
        assert head["Unit"] == expect_units[ch.code[12:14]]
        assert float(head["Sampling interval"]) == pytest.approx(0.001)
        assert int(head["Number of samples"]) == len(vals)
        np.testing.assert_allclose(vals, ch.values, rtol=1e-9, equal_nan=True)
    # the gap (frames 50-52) is NOVALUE; values scaled to SI
    head, ax = got["11HEADCG00H3ACXV"]
    assert np.isnan(ax[50:53]).all() and np.isfinite(ax[:50]).all()
    assert head["Channel frequency class"] == "180"
    np.testing.assert_allclose(ax[:50], tab["ax_head_m_s2"][:50], rtol=1e-9)
    _, ds = got["11HEADCG00H3DSXV"]
    np.testing.assert_allclose(ds[:50], tab["dx_car_mm"][:50] / 1000, rtol=1e-9, atol=1e-15)
    _, av = got["11HEAD0000H3AVZV"]
    np.testing.assert_allclose(av[:50], np.radians(tab["wz_head_deg_s"][:50]), rtol=1e-9)
    _, d2 = got["11HEAD0002H3DCRV"]
    np.testing.assert_allclose(d2, np.linspace(200, 150, 5) / 1000)
    # and the module's own reader, with a wildcard code
    back = read_isomme_channels(test_dir, ["??HEADCG00??ACXV", "11HEAD0001H3DCRV"])
    assert back["??HEADCG00??ACXV"].code == "11HEADCG00H3ACXV"
    np.testing.assert_allclose(back["11HEAD0001H3DCRV"].values, np.linspace(80, 40, 5) / 1000)
    assert back["11HEAD0001H3DCRV"].name == "Minimum distance head to steering_wheel"
    with pytest.raises(MdhInputError, match="matches 4 channels"):
        read_isomme_channels(test_dir, ["??HEADCG00??AC?V"])
    with pytest.raises(MdhInputError, match="no channel matches"):
        read_isomme_channels(test_dir, ["11HEAD0000H3ACXA"])
    # a second export replaces the folder atomically
    export_isomme(tmp_path, "MDH001", chans[:2])
    assert len(_independent_parse(test_dir)[1]) == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_export_read_back_by_pyisomme(tmp_path):
    pyisomme = pytest.importorskip("pyisomme")
    tab = _kin_table()
    chans = kinematics_channels(tab)
    test_dir = export_isomme(tmp_path, "MDH002", chans)
    iso = pyisomme.Isomme().read(test_dir)
    codes = [c.code for c in iso.channels]
    assert codes == [c.code for c in chans]
    for ch in iso.channels:
        mine = next(c for c in chans if c.code == ch.code)
        assert str(ch.unit.to_isomme()) == mine.unit or ch.unit.is_equivalent(pyisomme.unit.Unit(mine.unit))
        np.testing.assert_allclose(np.asarray(ch.get_data(), dtype=float), mine.values, rtol=1e-9, equal_nan=True)


def test_export_rejects_bad_input(tmp_path):
    ch = IsoChannel("11HEAD0000H3ACXV", "a", "m/(s*s)", 0.0, 1e-3, np.zeros(3))
    with pytest.raises(MdhInputError, match="appears twice"):
        export_isomme(tmp_path, "T1", [ch, ch])
    with pytest.raises(MdhInputError, match="test number"):
        export_isomme(tmp_path, "a/b", [ch])
    with pytest.raises(MdhInputError, match="no channels"):
        export_isomme(tmp_path, "T1", [])
    assert to_m_s2(IsoChannel("X" * 16, "", "g", 0, 1, np.array([1.0])))[0] == pytest.approx(G0_M_S2)
    with pytest.raises(MdhInputError, match="not an acceleration unit"):
        to_m_s2(IsoChannel("X" * 16, "", "N", 0, 1, np.array([1.0])))


def test_align_by_xcorr_recovers_a_known_offset():
    t = np.arange(0, 200, 1.0)
    pulse = lambda tt: np.exp(-((tt - 90) / 12) ** 2) + 0.4 * np.exp(-((tt - 130) / 6) ** 2)  # noqa: E731
    ts = np.arange(-50, 250, 0.1)
    offset, corr = align_by_xcorr(t, pulse(t), ts, pulse(ts - 3.37))
    assert offset == pytest.approx(3.37, abs=0.01)
    assert corr > 0.999


def test_compare_command_end_to_end(tmp_path):
    """Sensor = analytic head acceleration at 10 kHz, shifted by 4.2 ms, noisy, in g; film = truth poses."""
    n, fps = 200, 1000.0
    fr = np.arange(n)
    tab = kinematics_table(sw.head_pose_truth(fr, n), fr * 1000 / fps, fr, cfc=180)
    from mdh_core.crashlab.kinematics import write_kinematics_csv

    kin_path = tmp_path / "kinematics_cfc180.csv"
    write_kinematics_csv(kin_path, tab)
    # sensor: head-frame acceleration of the closed form sampled at 10 kHz (fine frames)
    fine = np.arange(0, (n - 1) * 10 + 1) / 10.0
    fine_tab = kinematics_table(sw.head_pose_truth(fine, n), fine, None, cfc=None)
    a_sens = np.column_stack([fine_tab[f"a{a}_head_m_s2"] for a in "xyz"])
    rng = np.random.default_rng(2)
    a_sens = a_sens + rng.normal(0, 2.0, a_sens.shape)
    shift_ms = 4.2
    chans = [IsoChannel(f"11HEAD0000H3AC{a.upper()}0", f"head acc {a}", "g", (fine[0] + shift_ms) / 1000, 1e-4,
                        a_sens[:, i] / G0_M_S2, None, "transducer") for i, a in enumerate("xyz")]
    export_isomme(tmp_path, "SENSOR", chans)
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    add_compare_parser(sub)
    args = parser.parse_args(["compare", str(kin_path), "--isomme", str(tmp_path / "SENSOR"), "--out", str(tmp_path / "cmp")])
    assert args.func(args) == 0
    rep = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert rep["offset_ms"] == pytest.approx(shift_ms, abs=0.05)
    assert rep["correlation"] > 0.99
    assert rep["film_cfc_hz"] == 180.0 and rep["sensor_cfc_hz"] == 180.0
    assert abs(rep["peak_resultant_film_g"] - rep["peak_resultant_sensor_g"]) < 1.0
    assert (tmp_path / "cmp" / "compare.png").stat().st_size > 10000
    bad = parser.parse_args(["compare", str(kin_path), "--isomme", str(tmp_path / "SENSOR"), "--codes", "A,B",
                             "--out", str(tmp_path / "cmp")])
    with pytest.raises(MdhInputError, match="three codes"):
        bad.func(bad)


def test_film_filter_equals_sensor_filter_on_same_signal():
    """Sanity of the comparison premise: the same CFC on film-rate and sensor-rate samples of one
    band-limited signal agrees (filter defined in Hz, not in samples)."""
    f = lambda t: np.sin(2 * np.pi * 15 * t) + 0.3 * np.sin(2 * np.pi * 40 * t)  # noqa: E731
    t1 = np.arange(0, 0.3, 1e-3)
    t2 = np.arange(0, 0.3, 1e-4)
    y1 = cfc_filter(f(t1), 1000.0, 60)
    y2 = cfc_filter(f(t2), 10000.0, 60)[::10]
    assert np.abs(y1 - y2)[20:-20].max() < 2e-3
