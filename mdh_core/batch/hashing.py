"""Resume of ``mdh batch``: the input files of a case, their content digest, and the stamps.

Each finished task writes :data:`STAMP_NAME` into its output folder *last*, holding a key
(sha256 over the content of every input file, the mdh version and the options) and the size of
every output. A re-run skips a task whose key matches and whose outputs all exist with those
sizes; an interrupted run (no stamp) is redone. A task that failed on bad input
(:class:`~mdh_core.errors.MdhError`) with unchanged inputs is not retried (it would fail the same
way) unless asked; internal errors and lost workers are always retried. Input hashing reuses a
file's recorded sha256 when its size and modification time (ns) are unchanged, as ``git`` and
``make`` do, so a resume does not re-read gigabytes of video.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import json
import tomllib
from pathlib import Path

from mdh_core import __version__
from mdh_core.errors import MdhInputError

__all__ = [
    "STAMP_NAME",
    "CASE_LOG_NAME",
    "sha256_json",
    "read_toml",
    "input_files",
    "inputs_digest",
    "read_stamp",
    "current_stamp",
    "write_stamp",
]

#: The resume stamp in every task's output folder (written last).
STAMP_NAME = ".mdh_batch.json"
#: Each task's captured messages in its output folder (not an output: not listed in the stamp).
CASE_LOG_NAME = "batch_case.log"
#: Read size for content hashing (bytes).
HASH_CHUNK_BYTES = 1 << 20


def sha256_json(obj):
    """sha256 (hex) of ``obj`` as JSON with sorted keys (non-JSON values as ``str``).

    Parameters
    ----------
    obj : JSON-like
        Dicts, lists, strings, numbers; anything else is hashed through ``str``.

    Returns
    -------
    str
        64 hex digits.
    """
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def read_toml(path, what):
    """The parsed TOML file ``path``.

    Parameters
    ----------
    path : Path
    what : str
        What the file is, for the error ("case file", "sweep file").

    Returns
    -------
    dict

    Raises
    ------
    MdhInputError
        ``PATH: WHAT not found`` or ``PATH: invalid TOML (reason on one line)``.
    """
    if not path.is_file():
        raise MdhInputError(f"{path}: {what} not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise MdhInputError(f"{path}: invalid TOML ({' '.join(str(exc).split())})")


# ----------------------------------------------------------------------------- content hashing
def _referenced_paths(value, base):
    """Every string in a parsed TOML tree that names an existing file or folder beside ``base``."""
    if isinstance(value, dict):
        for v in value.values():
            yield from _referenced_paths(v, base)
    elif isinstance(value, list):
        for v in value:
            yield from _referenced_paths(v, base)
    elif isinstance(value, str) and value and "\n" not in value and len(value) < 4096:
        p = (base / value)
        with contextlib.suppress(OSError):
            if p.exists():
                yield p.resolve()


def input_files(case_path, extra=()):
    """The case file and every file it references (folders: every file inside, recursively).

    Any string of the case TOML that names an existing path relative to the case file counts,
    so inputs added by later versions of the format are hashed too.

    Parameters
    ----------
    case_path : path-like
    extra : iterable of path-like
        More inputs (e.g. the tracks of ``--from-tracks``).

    Returns
    -------
    list of Path
        Sorted, absolute, unique.

    Raises
    ------
    MdhInputError
        The case file is missing or not valid TOML.
    """
    case_path = Path(case_path).resolve()
    raw = read_toml(case_path, "case file")
    found = {case_path}
    for p in itertools.chain(_referenced_paths(raw, case_path.parent), (Path(e).resolve() for e in extra)):
        if p.is_dir():
            found.update(q.resolve() for q in p.rglob("*") if q.is_file())
        elif p.is_file():
            found.add(p)
    return sorted(found)


def _file_sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(HASH_CHUNK_BYTES):
            h.update(chunk)
    return h.hexdigest()


def inputs_digest(files, cache=None):
    """sha256 over the names and contents of ``files``.

    Parameters
    ----------
    files : list of Path
    cache : dict, optional
        ``str(path) -> [size, mtime_ns, sha256]`` from a previous stamp: a file whose size and
        modification time are unchanged is not read again.

    Returns
    -------
    digest : str
    records : dict
        The cache for the next run (same form).
    """
    cache = cache or {}
    h = hashlib.sha256()
    records = {}
    for p in files:
        st = p.stat()
        old = cache.get(str(p))
        if old and old[0] == st.st_size and old[1] == st.st_mtime_ns:
            sha = old[2]
        else:
            sha = _file_sha256(p)
        records[str(p)] = [st.st_size, st.st_mtime_ns, sha]
        h.update(f"{p}\0{sha}\n".encode())
    return h.hexdigest(), records


# ----------------------------------------------------------------------------- stamps
def read_stamp(out_dir):
    """The stamp of a task's output folder, or None (missing or unreadable)."""
    try:
        return json.loads((Path(out_dir) / STAMP_NAME).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _outputs_complete(out_dir, stamp):
    out = Path(out_dir)
    for name, size in stamp.get("outputs", {}).items():
        p = out / name
        if not p.is_file() or p.stat().st_size != size:
            return False
    return True


def current_stamp(out_dir, key, retry_failed):
    """The stamp of a task that need not run again, else None.

    Parameters
    ----------
    out_dir : path-like
        The task's output folder.
    key : str
        The task's resume key now (inputs, options, mdh version).
    retry_failed : bool
        Redo a task that failed on bad input although its key did not change.

    Returns
    -------
    dict or None
        The stamp when its key is ``key`` and either the task succeeded and every recorded
        output exists with its recorded size, or it failed on bad input (``error_kind``
        "input") and ``retry_failed`` is false.
    """
    st = read_stamp(out_dir)
    if st is None or st.get("key") != key:
        return None
    if st.get("status") == "ok" and _outputs_complete(out_dir, st):
        return st
    if st.get("status") == "failed" and st.get("error_kind") == "input" and not retry_failed:
        return st
    return None


def write_stamp(out_dir, stamp):
    """Write a task's stamp atomically, as the last file of its output folder.

    Parameters
    ----------
    out_dir : path-like
    stamp : dict
        ``key``, ``status`` ("ok"/"failed") and what the task records (error, seconds, ...);
        written with ``outputs`` (relative path -> size in bytes of every file of the folder
        but the stamp, :data:`CASE_LOG_NAME` and ``*.tmp``; empty unless ok) and ``mdh_version``.
    """
    from mdh_core.io.tables import atomic_write

    out = Path(out_dir)
    outputs = {}
    for p in sorted(out.rglob("*")):
        rel = p.relative_to(out).as_posix()
        if p.is_file() and rel not in (STAMP_NAME, CASE_LOG_NAME) and not p.name.endswith(".tmp"):
            outputs[rel] = p.stat().st_size
    stamp = dict(stamp, outputs=outputs if stamp.get("status") == "ok" else {}, mdh_version=__version__)
    with atomic_write(out / STAMP_NAME) as f:
        json.dump(stamp, f, indent=1)
