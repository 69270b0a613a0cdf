"""docs/case-reference.md against the code: the same keys, its examples load, its defaults hold, bad values fail.

The doc's tables are read as they stand (one table per ``##`` section, a key and an example per
row); the code's lists are the named ones in ``mdh_core.io.case`` and ``mdh_core.track.options``.
"""

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mdh_core.io.toml_text import dump_toml
from mdh_core.cli.main import main
from mdh_core.errors import MdhInputError
from mdh_core.geometry.camera import Camera, save_camera_json
from mdh_core.io import case as case_mod
from mdh_core.io.case import load_case
from mdh_core.io.tables import PointSet, write_points
from mdh_core.track.options import OPTION_KEYS, PER_TARGET_KEYS, resolve_options

DOC = Path(__file__).resolve().parents[1] / "docs" / "case-reference.md"
COLUMNS = ["key", "type", "unit", "default", "allowed values", "what it does", "example"]

#: Doc section -> (keys the code accepts there, where the section sits in a case made of the
#: doc's examples; None: top level).
SECTIONS = {
    "Top level": (case_mod.TOP_LEVEL_KEYS, None),
    "[cameras.<id>]": (case_mod.CAMERA_KEYS, ("cameras", "cam_left")),
    "[car]": (case_mod.CAR_KEYS, ("car",)),
    "[bodies.<name>]": (case_mod.BODY_KEYS, ("bodies", "head")),
    "[objects.<name>]": (case_mod.OBJECT_KEYS, ("objects", "steering_wheel")),
    "[tracking]": (case_mod.TRACKING_KEYS + tuple(OPTION_KEYS), ("tracking",)),
    "[solve]": (case_mod.SOLVE_KEYS, ("solve",)),
    "[tracking.targets.<id>]": (tuple(PER_TARGET_KEYS), ("tracking", "targets", "H1")),
}


def doc_sections():
    """``##`` heading (backticks stripped) -> list of row dicts (column -> cell, backticks kept)."""
    out, heading = {}, None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        if line.startswith("## "):
            heading = line[3:].strip().strip("`")
        elif line.startswith("|") and heading is not None:
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            assert len(cells) == len(COLUMNS), f"{DOC}: {heading}: row with {len(cells)} cells: {line}"
            if cells == COLUMNS or set(cells[0]) <= set("- "):
                continue
            out.setdefault(heading, []).append(dict(zip(COLUMNS, cells)))
    return out


def key_of(row):
    return row["key"].strip("`")


def example_of(row):
    """The example line's value (parsed TOML), or None for a table header like ``[tracking.targets.H1]``."""
    line = row["example"].strip("`")
    if line.startswith("["):
        return None
    key, _, _ = line.partition("=")
    assert key.strip() == key_of(row), f"{DOC}: example {line!r} does not set {key_of(row)}"
    return tomllib.loads(line)[key_of(row)]


def default_of(row):
    """The documented default if it is one TOML literal in backticks (else None: described in words)."""
    m = re.fullmatch(r"`([^`\[]+)`", row["default"])
    return tomllib.loads(f"v = {m.group(1)}")["v"] if m else None


def at(tree, path):
    for k in path or ():
        tree = tree.setdefault(k, {})
    return tree


def example_tree():
    """A case as a dict: every documented key set to its documented example."""
    tree = {}
    for heading, rows in doc_sections().items():
        if heading in SECTIONS:
            target = at(tree, SECTIONS[heading][1])
            target.update({key_of(r): example_of(r) for r in rows if example_of(r) is not None})
    return tree


@pytest.fixture
def case_dir(tmp_path):
    """The files the doc's example lines name (calibration and targets; meshes, video, seeds need not exist)."""
    (tmp_path / "calib").mkdir()
    (tmp_path / "targets").mkdir()
    save_camera_json(Camera("cam_left", (1024, 1024), np.array([[1000.0, 0, 511.5], [0, 1000.0, 511.5], [0, 0, 1]]),
                            np.zeros(5)), tmp_path / "calib" / "cam_left.json")
    write_points(tmp_path / "targets" / "car.csv", PointSet(("C1", "C2", "C3", "C4"), 100.0 * np.eye(4, 3)))
    write_points(tmp_path / "targets" / "head.csv", PointSet(("H1", "H2", "H3", "H4"), 50.0 * np.eye(4, 3)))
    return tmp_path


def write_case(case_dir, tree):
    path = case_dir / "case.toml"
    path.write_text(dump_toml(tree) + "\n", encoding="utf-8")
    return path


def load_and_resolve(path):
    case = load_case(path)
    return case, resolve_options(case.tracking.options, f"{case.path}: [tracking]")


def test_doc_tables_list_exactly_the_accepted_keys():
    sections = doc_sections()
    assert set(SECTIONS) <= set(sections), f"sections missing from {DOC}: {set(SECTIONS) - set(sections)}"
    for heading, (accepted, _) in SECTIONS.items():
        documented = [key_of(r) for r in sections[heading]]
        assert len(documented) == len(set(documented)), f"{heading}: a key documented twice"
        assert set(documented) == set(accepted), f"{heading}: doc {sorted(documented)} != code {sorted(accepted)}"
    tables = {re.sub(r"\.<\w+>$", "", key_of(r).strip("[]")) for r in sections["Tables"]}
    assert tables == set(case_mod.CASE_TABLES + case_mod.IGNORED_TABLES)


def test_every_documented_example_loads_and_reaches_the_code(case_dir):
    tree = example_tree()
    tree["synth"] = {"scenario": "anything", "truth": {"n": 1}}
    case, opts = load_and_resolve(write_case(case_dir, tree))
    assert case.fps == tree["fps"] and case.first_frame_time_ms == tree["first_frame_time_ms"]
    assert case.cameras["cam_left"].orientation == tree["cameras"]["cam_left"]["orientation"]
    assert case.cameras["cam_left"].video == (case_dir / tree["cameras"]["cam_left"]["video"]).resolve()
    assert case.bodies["head"].method == tree["bodies"]["head"]["method"]
    assert case.objects["steering_wheel"].mesh == (case_dir / tree["objects"]["steering_wheel"]["mesh"]).resolve()
    assert case.tracking.algorithm == tree["tracking"]["algorithm"]
    assert case.tracking.seeds == (case_dir / tree["tracking"]["seeds"]).resolve()
    per_target = tree["tracking"]["targets"]["H1"]
    for key in PER_TARGET_KEYS:
        assert getattr(opts.default, key) == tree["tracking"][key]
        assert getattr(opts.for_target("H1"), key) == per_target[key]
        assert per_target[key] != tree["tracking"][key], f"{key}: the per-target example must differ to show it acts"
    for key in OPTION_KEYS - PER_TARGET_KEYS - {"targets"}:
        assert getattr(opts, key) == tree["tracking"][key]


def test_documented_defaults_are_the_code_defaults(case_dir):
    tree = example_tree()
    required = {heading: {key_of(r) for r in rows if r["default"].startswith("required")}
                for heading, rows in doc_sections().items() if heading in SECTIONS}
    for heading, (_, path) in SECTIONS.items():      # keep only what the doc says is required
        section = at(tree, path)
        for key in [k for k in section if not isinstance(section[k], dict) and k not in required[heading]]:
            del section[key]
    case, opts = load_and_resolve(write_case(case_dir, tree))
    got = {"Top level": case, "[cameras.<id>]": case.cameras["cam_left"], "[bodies.<name>]": case.bodies["head"],
           "[tracking]": opts}
    checked = 0
    for heading, rows in doc_sections().items():
        for row in rows:
            default, key = default_of(row), key_of(row)
            if default is None or heading not in got:
                continue
            obj = opts.default if heading == "[tracking]" and key in PER_TARGET_KEYS else got[heading]
            if heading == "[tracking]" and key == "algorithm":
                obj = case.tracking
            assert getattr(obj, key) == default, f"{heading} {key}: doc default {default!r}, code {getattr(obj, key)!r}"
            checked += 1
    assert checked >= 12


@pytest.mark.parametrize("heading", list(SECTIONS) + ["Tables"])
def test_an_unknown_key_is_an_error_naming_it(case_dir, heading):
    tree = example_tree()
    if heading == "Tables":
        tree["bogus_table"] = {"x": 1}
    else:
        at(tree, SECTIONS[heading][1])["bogus_key"] = 1
    path = write_case(case_dir, tree)
    with pytest.raises(MdhInputError, match="bogus_") as e:
        load_and_resolve(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_per_target_table_of_no_case_target_is_an_error(case_dir):
    tree = example_tree()
    tree["tracking"]["targets"]["H9"] = {"min_quality": 0.5}
    with pytest.raises(MdhInputError, match=r"\[tracking.targets.H9\]: no target 'H9'"):
        load_case(write_case(case_dir, tree))


# ----------------------------------------------------------------------------- through the command line
@pytest.fixture(scope="module")
def video_case(tmp_path_factory):
    from synthetic.fastcase import SynthSpec, make_case

    return make_case(SynthSpec(video=True, n_frames=4, n_cameras=1, image_size=(640, 512), focal_px=1000.0, seed=2),
                     tmp_path_factory.mktemp("ref"), truth_distances=False)


def _wrong_type(value):
    return "x" if isinstance(value, (int, float)) else 5


#: Out-of-range values: (doc section, key, value).
OUT_OF_RANGE = [
    ("Top level", "fps", 0.0), ("Top level", "fps", float("inf")),
    ("[cameras.<id>]", "orientation", "wobbly"), ("[cameras.<id>]", "time_offset_ms", 2.5),
    ("[cameras.<id>]", "calibration", "calib/none.json"),
    ("[bodies.<name>]", "method", "4d"), ("[tracking]", "algorithm", "magic"),
    ("[tracking]", "target_kind", "star"), ("[tracking]", "target_radius_px", 0.5),
    ("[tracking]", "polarity", "grey"), ("[tracking]", "template", "drawn"),
    ("[tracking]", "min_quality", 1.5), ("[tracking]", "quality_drop", -0.1),
    ("[tracking]", "search_radius_px", 0.0), ("[tracking]", "seed_search_radius_px", -1.0),
    ("[tracking]", "lost_search_radius_px", float("nan")), ("[tracking]", "coast_frames", -1),
    ("[tracking]", "coast_frames", 2.5), ("[tracking]", "prediction", "jerk"), ("[tracking]", "workers", 0),
    ("[tracking]", "on_seed_failure", "retry"), ("[tracking]", "targets", 3),
    ("[tracking.targets.<id>]", "min_quality", 2.0), ("[tracking.targets.<id>]", "target_kind", "star"),
]


def bad_values():
    """(section, key, value): every documented key with a wrong type, then the out-of-range values."""
    cases = [(h, key_of(r), _wrong_type(example_of(r))) for h, rows in doc_sections().items() if h in SECTIONS
             for r in rows if example_of(r) is not None]
    return cases + OUT_OF_RANGE


@pytest.mark.parametrize("verb", ["track", "run"])
def test_bad_values_fail_in_one_line_naming_file_table_and_key(video_case, tmp_path, capsys, verb):
    base = tomllib.loads(video_case.read_text(encoding="utf-8"))
    first = {"cameras": next(iter(base["cameras"])), "bodies": next(iter(base["bodies"])),
             "objects": next(iter(base["objects"])), "targets": next(iter(base["tracking"]["targets"]))}
    failures = []
    for heading, key, value in bad_values():
        tree = tomllib.loads(video_case.read_text(encoding="utf-8"))
        path = SECTIONS[heading][1]
        if path is not None and len(path) > 1:          # the synthetic case's own camera, body, ... ids
            path = path[:-1] + (first[path[-2]],)
        at(tree, path)[key] = value
        case = video_case.resolve().with_name("bad.toml")
        case.write_text(dump_toml(tree) + "\n", encoding="utf-8")
        rc = main([verb, str(case), "--out", str(tmp_path / "out")])
        err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        table = "" if path is None else "[" + ".".join(path) + "]"
        ok = (rc == 2 and len(err) == 1 and err[0].startswith("mdh: error: ") and str(case) in err[0]
              and table in err[0] and key in err[0])
        if not ok:
            failures.append(f"{heading} {key} = {value!r}: rc {rc}, {err}")
    assert not failures, "\n".join(failures)
