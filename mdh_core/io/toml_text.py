"""TOML text written by mdh: literals, keys and small nested tables.

One writer for every place mdh writes TOML (``mdh init``'s and ``mdh seed``'s case edits,
``mdh batch synth``'s scenario files, the synthetic case writer). Hand-written (a few lines)
rather than adding a TOML-writer dependency: the values are plain str, int, float, bool and
arrays of them, and everything written is read back by ``tomllib``.
"""

import json
import re

import numpy as np

__all__ = ["toml_value", "toml_key", "dump_toml"]

#: Keys written bare; any other key is quoted.
_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_value(v):
    """TOML literal of a bool, int, float (``repr``), str or (nested) sequence of them.

    Strings are TOML basic strings (JSON's escaping, which TOML shares; non-ASCII kept).

    Raises
    ------
    TypeError
        Any other type (TOML has no null).
    """
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def toml_key(name):
    """``name`` as a TOML key: bare when it can be, else quoted."""
    return name if _BARE_KEY.match(name) else json.dumps(name, ensure_ascii=False)


def dump_toml(tree, prefix=""):
    """A nested dict as TOML text (scalars and arrays first, then sub-tables)."""
    lines = [f"{toml_key(k)} = {toml_value(v)}" for k, v in tree.items() if not isinstance(v, dict)]
    for k, v in tree.items():
        if isinstance(v, dict):
            name = f"{prefix}.{toml_key(k)}" if prefix else toml_key(k)
            lines += ["", f"[{name}]", dump_toml(v, name)]
    return "\n".join(lines)
