"""mdh_core.io.toml_text against tomllib (the reader): what is written reads back as the same values."""

import tomllib

import numpy as np
import pytest

from mdh_core.io.toml_text import dump_toml, toml_key, toml_value


def test_dump_toml_round_trip():
    tree = {"name": 'a "q" \\ é\n\t', "n": 3, "x": 0.1, "ok": True, "l": [1, 2.5], "big": 1e300, "tiny": 5e-324,
            "t": {"u": [[1, 2], [3, 4]], "v": {"w": "z"}}, "targets": {"C 01": {"r": 2.0}, "H.1": {"k": "dot"}}}
    assert tomllib.loads(dump_toml(tree)) == tree


def test_values_and_keys():
    assert toml_value(np.float64(0.1)) == "0.1" and toml_value(np.int64(7)) == "7"
    assert toml_value(np.bool_(True)) == "true"
    assert tomllib.loads(f"x = {toml_value(1 / 3)}")["x"] == 1 / 3          # repr: exact round trip
    assert toml_key("cam_0") == "cam_0" and toml_key("C 01") == '"C 01"'
    with pytest.raises(TypeError, match="no TOML form for NoneType"):
        toml_value(None)
