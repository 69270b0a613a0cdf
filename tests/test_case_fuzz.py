"""Fuzz the case loader: many broken variants of a valid synthetic case, each a one-line error.

The base is a ``synthetic.fastcase`` case.toml completed so that every table holds every key it
accepts (the lists of ``mdh_core.io.case`` and ``mdh_core.track.options``). From it: every key
misspelt by one edit (each deletion and substitution, insertions at the start, middle and end),
every value replaced by values of wrong types or out of range, every table replaced by a
scalar, unknown tables at every level, duplicated tables and keys, emptied tables. Each must
raise :class:`MdhInputError` whose message starts with the case file, names the key or table
(and the table it lies in) and, for a misspelling, suggests the key meant. A few variants also
go through ``python -m mdh_core.cli solve`` / ``track``: exit 2, one stderr line, nothing written.
"""

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mdh_core.errors import MdhInputError
from mdh_core.io import case as case_mod
from mdh_core.io.case import load_case
from mdh_core.io.toml_text import dump_toml
from mdh_core.track.options import OPTION_KEYS, PER_TARGET_KEYS
from synthetic.fastcase import SynthSpec, make_case

ROOT = Path(__file__).resolve().parents[1]
#: Tables whose keys are free names (camera ids, body and object names, target ids).
NAMED = {("cameras",), ("bodies",), ("objects",), ("tracking", "targets")}
#: Tables that may be empty (all defaults, or none of them).
MAY_BE_EMPTY = {("bodies",), ("objects",), ("tracking",), ("tracking", "targets"), ("solve",)}
#: Paths that need not exist for ``load_case`` (only for the verbs that read them): any
#: non-empty string is valid.
UNCHECKED_PATHS = {"video", "mesh", "seeds", "corrections"}
#: Keys whose range the other options' work may change (per-camera offsets): only wrong types here.
TYPES_ONLY = {"time_offset_ms", "first_frame_time_ms"}
#: A tracker option of every key, set in the base case (values valid and unlike the defaults).
TRACKING_OPTIONS = {"target_kind": "quadrant", "target_radius_px": 8.0, "polarity": "dark", "template": "image",
                    "min_quality": 0.55, "quality_drop": 0.04, "search_radius_px": 3.5, "seed_search_radius_px": 4.5,
                    "lost_search_radius_px": 6.5, "coast_frames": 20, "prediction": "acceleration", "workers": 1,
                    "on_seed_failure": "error", "shutter_fraction": 0.25, "quality_lost_frames": 2,
                    "scale_tracking": True, "model_fit": False}
PER_TARGET = {"target_kind": "dot", "target_radius_px": 6.5, "polarity": "bright", "template": "rendered",
              "min_quality": 0.5, "quality_drop": 0.05, "search_radius_px": 4.0, "seed_search_radius_px": 5.0,
              "lost_search_radius_px": 8.0}


def allowed_at(table):
    """The keys (and sub-tables) the table at path ``table`` accepts."""
    if table == ():
        return case_mod.TOP_LEVEL_KEYS + case_mod.CASE_TABLES + case_mod.IGNORED_TABLES
    if table == ("tracking",):
        return case_mod.TRACKING_KEYS + tuple(sorted(OPTION_KEYS))
    if table[:2] == ("tracking", "targets") and len(table) == 3:
        return tuple(sorted(PER_TARGET_KEYS))
    return {"cameras": case_mod.CAMERA_KEYS, "car": case_mod.CAR_KEYS, "bodies": case_mod.BODY_KEYS,
            "objects": case_mod.OBJECT_KEYS, "solve": case_mod.SOLVE_KEYS}[table[0]]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """(case folder, parsed tree of a case that loads, with every accepted key set)."""
    folder = make_case(SynthSpec(n_frames=6, n_cameras=2, seed=7), tmp_path_factory.mktemp("fuzz"),
                       truth_distances=False).parent
    tree = tomllib.loads((folder / "case.toml").read_text(encoding="utf-8"))
    del tree["synth"]  # accepted unread: nothing to break there
    tree["check_video_fps"] = False
    tree["solve"] = {"fill_gaps_ms": 3.0, "camera_model": "smooth"}
    for cam_id, cam in tree["cameras"].items():
        cam.update(video=f"video/{cam_id}", time_offset_ms=0.0,  # need not exist for load_case
                   calibration_id=cam_id)
    head_id = (folder / "targets" / "head.csv").read_text().splitlines()[1].split(",")[0]
    tree["tracking"].update(TRACKING_OPTIONS, corrections="corrections.csv", targets={head_id: dict(PER_TARGET)})
    load_case(write(folder, tree))
    for path, value in walk(tree):                # every table has every key it accepts
        if isinstance(value, dict) and path not in NAMED:
            assert set(value) >= set(allowed_at(path)) - {"synth"}, path
    return folder, tree


def write(folder, tree, name="case.toml"):
    p = folder / name
    p.write_text(dump_toml(tree) + "\n", encoding="utf-8")
    return p


def walk(tree, path=()):
    """``(path, value)`` of every key and table below ``tree`` (the root first)."""
    if path == ():
        yield (), tree
    for k, v in tree.items():
        yield path + (k,), v
        if isinstance(v, dict):
            yield from walk(v, path + (k,))


def replaced(tree, path, key=None, value=None, drop=False):
    """A copy of ``tree`` with the entry at ``path`` renamed to ``key`` or given ``value``."""
    import copy

    out = copy.deepcopy(tree)
    parent = out
    for k in path[:-1]:
        parent = parent[k]
    if key is not None:
        parent[key] = parent.pop(path[-1])
    else:
        parent[path[-1]] = value
    return out


def one_edit(name):
    """Misspellings of ``name`` by one edit: deletions (first, middle, last letter), substitutions
    (first, middle, last), insertions (start, middle, end) and swapping the middle two letters."""
    ends = sorted({0, len(name) // 2, len(name) - 1})
    out = {name[:i] + name[i + 1:] for i in ends}
    out |= {name[:i] + ("q" if name[i] != "q" else "z") + name[i + 1:] for i in ends}
    out |= {name[:i] + "x" + name[i:] for i in (0, len(name) // 2, len(name))}
    m = len(name) // 2
    out.add(name[:m - 1] + name[m] + name[m - 1] + name[m + 1:])
    return sorted(out - {"", name})


def error_of(path):
    with pytest.raises(MdhInputError) as e:
        load_case(path)
    msg = str(e.value)
    assert msg.startswith(str(path)), msg
    return msg


def where_of(table):
    """How a message names the table at path ``table`` (nothing at the top level)."""
    return "[" + ".".join(table) if table else ""


def test_every_key_misspelt_is_named_with_a_suggestion(base):
    folder, tree = base
    n = 0
    for path, _ in list(walk(tree)):
        if not path or path[:-1] in NAMED:
            continue                                 # a free name, not a key
        table, key = path[:-1], path[-1]
        for wrong in one_edit(key):
            if wrong in allowed_at(table):
                continue                             # another valid key
            msg = error_of(write(folder, replaced(tree, path, key=wrong)))
            assert wrong in msg and where_of(table) in msg, msg
            assert f"(did you mean {key!r}?)" in msg, msg
            n += 1
    assert n > 300


def wrong_values(value):
    """Values of other types than ``value`` (and out-of-range ones for numbers)."""
    if isinstance(value, str):
        return [5, 1.5, True, ["x"], {"a": 1}, "", value + "_not"]
    if isinstance(value, bool):
        return ["x", 1, 0.0, [True], {"a": 1}]
    return ["x", True, [1.0], {"a": 1}, -1.0]


def test_every_value_of_a_wrong_type_or_range_is_named(base):
    folder, tree = base
    n = 0
    for path, value in list(walk(tree)):
        if not path:
            continue
        table, key = path[:-1], path[-1]
        values = [5, "x"] if isinstance(value, dict) else wrong_values(value)
        if key in TYPES_ONLY:
            values = [v for v in values if not isinstance(v, float)]
        for wrong in values:
            if key in UNCHECKED_PATHS and isinstance(wrong, str) and wrong:
                continue
            msg = error_of(write(folder, replaced(tree, path, value=wrong)))
            assert key in msg and where_of(table) in msg, msg
            n += 1
    assert n > 200


def test_unknown_tables_at_every_level_are_named(base):
    folder, tree = base
    tables = [p for p, v in walk(tree) if isinstance(v, dict)]
    for table in tables:
        msg = error_of(write(folder, replaced(tree, table + ("bogus_table",), value={"x": 1})))
        assert "bogus_table" in msg and where_of(table) in msg, msg
    assert len(tables) >= 10


def test_duplicate_tables_and_keys_name_them(base):
    folder, tree = base
    lines = dump_toml(tree).splitlines()
    n = 0
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        p = folder / "case.toml"
        # a key or table header twice in a row (a table header twice: declared twice)
        p.write_text("\n".join(lines[: i + 1] + [line] + lines[i + 1:]) + "\n", encoding="utf-8")
        msg = error_of(p)
        assert "invalid TOML" in msg and line.split("=")[0].strip() in msg, msg
        n += 1
    assert n > 40


def test_emptied_tables_load_or_name_the_table(base):
    folder, tree = base
    for table, value in list(walk(tree)):
        if not isinstance(value, dict) or not table:
            continue
        emptied = replaced(tree, table, value={})
        if table == ("bodies",):
            emptied["tracking"]["targets"] = {}      # no body: its targets' per-target tables go too
        p = write(folder, emptied)
        if table in MAY_BE_EMPTY or table[:2] == ("tracking", "targets"):
            load_case(p)                             # all defaults
        else:
            msg = error_of(p)
            assert where_of(table) in msg, msg


def test_misspelt_tracking_option_fails_mdh_solve(base, tmp_path):
    """A tracker option misspelt fails ``mdh solve`` too (it used to pass: only tracking verbs checked)."""
    folder, tree = base
    p = write(folder, replaced(tree, ("tracking", "coast_frames"), key="coast_frame"), "solve_bad.toml")
    from mdh_core.cli import main

    assert main(["solve", str(p), "--tracks", str(folder / "tracks.csv"), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


#: (path, how: "key" renames it to ``what``, "value" sets it to ``what``, verb): broken cases
#: run through the command line (in parallel: each run mostly imports numpy, OpenCV, scipy).
CLI_SAMPLES = [
    (("cameras", "cam_1", "orientation"), "key", "orientaton", "solve"),
    (("tracking", "search_radius_px"), "value", -2.0, "solve"),
    (("fps",), "key", "fsp", "track"),
]


def test_cli_exits_2_with_one_line_and_writes_nothing(base, tmp_path):
    folder, tree = base
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "blender_addon")]))
    runs = []
    for i, (path, how, what, verb) in enumerate(CLI_SAMPLES):
        bad = replaced(tree, path, **({"key": what} if how == "key" else {"value": what}))
        case_path = write(folder, bad, f"cli_{i}.toml")
        out = tmp_path / f"out_{i}"
        args = [sys.executable, "-m", "mdh_core.cli", verb, str(case_path), "--out", str(out)]
        if verb == "solve":
            args += ["--tracks", str(folder / "tracks.csv")]
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        runs.append((path, how, what, case_path, out, proc))
    for path, how, what, case_path, out, proc in runs:
        _, stderr = proc.communicate(timeout=120)
        lines = stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, stderr
        assert lines[0].startswith(f"mdh: error: {case_path}") and path[-1] in lines[0], lines[0]
        if how == "key":
            assert what in lines[0] and f"did you mean {path[-1]!r}" in lines[0], lines[0]
        assert not out.exists() or not any(out.iterdir())
