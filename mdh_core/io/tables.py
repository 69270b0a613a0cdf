"""Readers and writers for the contract's CSV tables, and atomic output files.

Tables (see docs/contract.md): points ``id,x,y,z``; 2-D tracks ``frame,camera,target,u,v[,quality]``;
poses ``frame,time_ms,body,qw,qx,qy,qz,x,y,z``; camera poses ``frame,camera,qw,qx,qy,qz,x,y,z``;
distances ``frame,time_ms,body,object,distance_mm,body_x,body_y,body_z,object_x,object_y,object_z``.

Readers accept extra columns and any column order, and raise :class:`MdhInputError` with a
one-line message naming the file, the row (1-based line number in the file) and the problem.
Writers write the contract columns first, in order, then any extra columns.
"""

import contextlib
import csv
import errno
import math
import os
import re
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError
from mdh_core.geometry.transforms import quat_xyz_from_transform, transform_from_quat_xyz

# --- named tolerances, with their units ---
#: Quaternion norms within this of 1 are accepted from files (dimensionless).
QUATERNION_NORM_TOL = 1e-6


POINT_COLUMNS = ("id", "x", "y", "z")
TRACK_COLUMNS = ("frame", "camera", "target", "u", "v")
POSE_COLUMNS = ("frame", "time_ms", "body", "qw", "qx", "qy", "qz", "x", "y", "z")
CAMERA_POSE_COLUMNS = ("frame", "camera", "qw", "qx", "qy", "qz", "x", "y", "z")
DISTANCE_COLUMNS = (
    "frame", "time_ms", "body", "object", "distance_mm",
    "body_x", "body_y", "body_z", "object_x", "object_y", "object_z",
)


# ----------------------------------------------------------------------------- atomic output
#: Coordinates (mm) and pixel positions read from tables must be below this in magnitude: 10 km,
#: or 10^7 px, is no real value, and larger ones overflow the geometry (1e300 squared is inf).
MAX_ABS_COORD = 1e7
#: Frame numbers must be below this (2^31: 24 days of film at 1000 fps).
MAX_FRAME = 2 ** 31
#: Characters a target, camera or body id cannot hold: the tables are CSV without quoting.
_ID_FORBIDDEN = set(',"\'\n\r\t')

#: Temporary files and folders beside an output carry their writer's PID (``.<name>.mdh<PID>-...``),
#: so that a later run can remove those left by a killed writer (:func:`remove_stale_temporaries`).
_TMP_RE = re.compile(r"^\..*\.mdh(\d+)-[^/]*$")


def temp_prefix(name):
    """Prefix of a temporary file beside the output ``name``: ``.<name>.mdh<PID>-``."""
    return f".{name}.mdh{os.getpid()}-"


def _umask():
    """The process umask: from ``/proc/self/status`` on Linux (no change, thread-safe), else set and
    put back at once."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def output_mode(directory=False):
    """Permission bits of a new output: ``0o666`` (files) or ``0o777`` (folders) less the umask."""
    return (0o777 if directory else 0o666) & ~_umask()


def _pid_alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder):
    """Remove the temporary files and folders in ``folder`` whose writer process is gone.

    Returns
    -------
    list of Path
        What was removed.
    """
    import shutil

    removed = []
    folder = Path(folder)
    try:
        entries = list(folder.iterdir())
    except OSError:
        return removed
    for p in entries:
        m = _TMP_RE.match(p.name)
        if not m or int(m.group(1)) == os.getpid() or _pid_alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
            removed.append(p)
    return removed


def write_error(path, exc):
    """:class:`MdhInputError` for an ``OSError`` met while writing the output ``path``."""
    reason = exc.strerror or str(exc)
    if exc.errno == errno.ENOSPC:
        reason = "no space left on the device (disk full)"
    return MdhInputError(f"{path}: cannot write the output: {reason}")


def _finish(tmp, path):
    """Give the temporary ``tmp`` the umask's permissions and rename it to ``path``."""
    os.chmod(tmp, output_mode())
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_write(path, mode="w", newline=""):
    """Open a temporary file beside ``path``; on success rename it to ``path``.

    An exception inside the block removes the temporary file, so an interrupted run never
    leaves a half-written file under its final name. The file gets the permissions the umask
    allows (``0644`` with umask ``022``), not ``mkstemp``'s ``0600``; an ``OSError`` while
    writing (a full disk, a read-only folder) is an :class:`MdhInputError` naming ``path``.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.name), suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise write_error(path, exc) from None
    try:
        kwargs = {} if "b" in mode else {"newline": newline, "encoding": "utf-8"}
        try:
            with os.fdopen(fd, mode, **kwargs) as f:
                yield f
                f.flush()
                os.fsync(f.fileno())
            _finish(tmp, path)
        except OSError as exc:
            if exc.filename is not None and Path(exc.filename) not in (Path(tmp), path):
                raise  # not this file's error
            raise write_error(path, exc) from None
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_output_path(path):
    """Context manager giving a temporary path beside ``path`` (same suffix) for libraries
    that write files themselves (matplotlib, OpenCV); renamed to ``path`` on success, with the
    umask's permissions."""
    path = Path(path)

    @contextlib.contextmanager
    def _cm():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=temp_prefix(path.stem), suffix=path.suffix, dir=path.parent)
            os.close(fd)
        except OSError as exc:
            raise write_error(path, exc) from None
        try:
            yield Path(tmp)
            try:
                _finish(tmp, path)
            except OSError as exc:
                raise write_error(path, exc) from None
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise

    return _cm()


# ----------------------------------------------------------------------------- generic reading
def _read_rows(path, required, what):
    """Read a CSV file; return (columns dict name -> list of str, line numbers)."""
    path = Path(path)
    if not path.is_file():
        raise MdhInputError(f"{path}: {what} file not found")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise MdhInputError(f"{path}: empty file, expected a header row {','.join(required)}")
            missing = [c for c in required if c not in header]
            if missing:
                raise MdhInputError(
                    f"{path}: missing column(s) {', '.join(missing)} (header is {','.join(header)})"
                )
            rows = []
            lines = []
            for lineno, row in enumerate(reader, start=2):
                if row and (len(row) > 1 or row[0].strip()):
                    rows.append(row)
                    lines.append(lineno)
            bad = [i for i, r in enumerate(rows) if len(r) != len(header)]
            if bad:
                raise MdhInputError(
                    f"{path}: row {lines[bad[0]]} has {len(rows[bad[0]])} fields, the header has {len(header)}"
                )
            columns = list(zip(*rows)) if rows else [()] * len(header)
            cols = {h: list(map(str.strip, c)) for h, c in zip(header, columns)}
    except UnicodeDecodeError:
        raise MdhInputError(f"{path}: not a UTF-8 text CSV file")
    except csv.Error as exc:
        raise MdhInputError(f"{path}: malformed CSV ({exc})")
    return cols, np.asarray(lines, dtype=int)


def _floats(path, cols, name, lines, allow_nan=False, limit=None):
    """Column ``name`` as floats; finite unless ``allow_nan``; ``|x| < limit`` when a limit is given."""
    try:  # fast path: numpy parses the whole column at once
        out = np.array(cols[name], dtype=float)
        if (allow_nan or np.isfinite(out).all()) and (limit is None or not (np.abs(out) >= limit).any()):
            return out
    except ValueError:
        pass
    out = np.empty(len(lines))  # slow path: find the offending row for the message
    for i, s in enumerate(cols[name]):
        try:
            out[i] = float(s)
        except ValueError:
            raise MdhInputError(f"{path}: row {lines[i]}: column {name} is not a number ({s!r})")
        if not allow_nan and not math.isfinite(out[i]):
            raise MdhInputError(f"{path}: row {lines[i]}: column {name} is {s}, a finite number is needed")
        if limit is not None and abs(out[i]) >= limit:
            raise MdhInputError(f"{path}: row {lines[i]}: column {name} is {s}, beyond any real value "
                                f"(|{name}| must be below {limit:g})")
    return out


def _ints(path, cols, name, lines, limit=MAX_FRAME):
    """Column ``name`` as integers in ``[0, limit)``."""
    try:
        out = np.array(cols[name], dtype=np.int64)
        if (out >= 0).all() and (out < limit).all():
            return out
    except (ValueError, OverflowError):
        pass
    out = np.empty(len(lines), dtype=np.int64)
    for i, s in enumerate(cols[name]):
        try:
            v = int(s)
        except ValueError:
            raise MdhInputError(f"{path}: row {lines[i]}: column {name} must be an integer ({s!r})")
        if v < 0:
            raise MdhInputError(f"{path}: row {lines[i]}: column {name} must be >= 0 ({s})")
        if v >= limit:
            raise MdhInputError(f"{path}: row {lines[i]}: column {name} is {s}, it must be below {limit}")
        out[i] = v
    return out


def _strings(path, cols, name, lines):
    vals = np.asarray(cols[name], dtype=object)
    empty = np.flatnonzero(vals == "")
    if len(empty):
        raise MdhInputError(f"{path}: row {lines[empty[0]]}: column {name} is empty")
    return vals


def check_id(path, lineno, kind, value):
    """An id (target, camera, body) must not hold a comma, quote or control character: the
    tables are written without quoting, so such an id would not read back."""
    bad = sorted(set(str(value)) & _ID_FORBIDDEN)
    if bad:
        where = f"{path}: row {lineno}: " if lineno is not None else f"{path}: "
        raise MdhInputError(f"{where}{kind} {value!r} contains {bad[0]!r}; ids cannot hold a comma, quote, "
                            f"tab or line break")


def _check_ids(path, vals, lines, kind):
    bad = [v for v in set(vals) if set(v) & _ID_FORBIDDEN]
    if bad:
        i = min(np.flatnonzero(vals == v)[0] for v in bad)
        check_id(path, lines[i], kind, vals[i])


def _fmt(x):
    return repr(float(x)) if math.isfinite(x) else ""


# ----------------------------------------------------------------------------- points
@dataclass(frozen=True)
class PointSet:
    """Named 3-D points in one frame (car targets in ``car``, body targets in the body frame).

    Attributes
    ----------
    ids : tuple of str, length N
    xyz_mm : ndarray, shape (N, 3)
    source : str
        File they came from, for messages.
    """

    ids: tuple
    xyz_mm: np.ndarray
    source: str = ""

    def __len__(self):
        return len(self.ids)

    def index(self):
        """Dict id -> row index."""
        return {t: i for i, t in enumerate(self.ids)}

    def subset(self, ids):
        """Coordinates (M, 3) of the given ids, in that order."""
        idx = self.index()
        return self.xyz_mm[[idx[i] for i in ids]]


def read_points(path, what="points"):
    """Read an ``id,x,y,z`` table; ids must be unique and coordinates finite."""
    cols, lines = _read_rows(path, POINT_COLUMNS, what)
    ids = _strings(path, cols, "id", lines)
    _check_ids(path, ids, lines, "id")
    seen = {}
    for i, t in enumerate(ids):
        if t in seen:
            raise MdhInputError(f"{path}: row {lines[i]}: duplicate id {t!r} (first at row {seen[t]})")
        seen[t] = lines[i]
    xyz = np.column_stack([_floats(path, cols, c, lines, limit=MAX_ABS_COORD) for c in "xyz"]) \
        if len(lines) else np.zeros((0, 3))
    return PointSet(tuple(str(t) for t in ids), xyz, str(path))


def write_points(path, points):
    """Write a :class:`PointSet` as ``id,x,y,z``."""
    with atomic_write(path) as f:
        f.write(",".join(POINT_COLUMNS) + "\n")
        for t, p in zip(points.ids, points.xyz_mm):
            f.write(f"{t},{_fmt(p[0])},{_fmt(p[1])},{_fmt(p[2])}\n")


# ----------------------------------------------------------------------------- 2-D tracks
@dataclass(frozen=True)
class Tracks:
    """2-D observations: one row per target seen in one camera image.

    Attributes
    ----------
    frame : ndarray of int, shape (N,)
    camera, target : ndarray of str (object), shape (N,)
    uv_px : ndarray, shape (N, 2)
    quality : ndarray, shape (N,); NaN where the file had no quality
    source : str
    """

    frame: np.ndarray
    camera: np.ndarray
    target: np.ndarray
    uv_px: np.ndarray
    quality: np.ndarray
    source: str = ""

    def __len__(self):
        return len(self.frame)

    def select(self, mask):
        return Tracks(self.frame[mask], self.camera[mask], self.target[mask],
                      self.uv_px[mask], self.quality[mask], self.source)


def read_tracks(path, cameras=None, targets=None):
    """Read a ``frame,camera,target,u,v[,quality]`` table.

    Parameters
    ----------
    path : path-like
    cameras : collection of str, optional
        Known camera ids: a row naming another camera is an error.
    targets : collection of str, optional
        Known target ids (car and bodies): a row naming another target is an error.

    Returns
    -------
    Tracks
    """
    cols, lines = _read_rows(path, TRACK_COLUMNS, "tracks")
    frame = _ints(path, cols, "frame", lines)
    camera = _strings(path, cols, "camera", lines)
    target = _strings(path, cols, "target", lines)
    _check_ids(path, camera, lines, "camera")
    _check_ids(path, target, lines, "target")
    uv = np.column_stack([_floats(path, cols, c, lines, limit=MAX_ABS_COORD) for c in "uv"]) \
        if len(lines) else np.zeros((0, 2))
    quality = _floats(path, cols, "quality", lines) if "quality" in cols else np.full(len(lines), np.nan)
    if cameras is not None:
        known = set(cameras)
        bad = np.flatnonzero([c not in known for c in camera])
        if len(bad):
            raise MdhInputError(f"{path}: row {lines[bad[0]]}: unknown camera {camera[bad[0]]!r} "
                                f"(the case has {', '.join(sorted(known))})")
    if targets is not None:
        known = set(targets)
        bad = np.flatnonzero([t not in known for t in target])
        if len(bad):
            raise MdhInputError(f"{path}: row {lines[bad[0]]}: unknown target {target[bad[0]]!r} "
                                f"(not in the case's target files)")
    if len(lines):
        _, cam_code = np.unique(camera.astype(str), return_inverse=True)
        _, tgt_code = np.unique(target.astype(str), return_inverse=True)
        key = (frame * (cam_code.max() + 1) + cam_code) * (tgt_code.max() + 1) + tgt_code
        order = np.argsort(key, kind="stable")
        dup = np.flatnonzero(np.diff(key[order]) == 0)
        if len(dup):
            i, j = order[dup[0]], order[dup[0] + 1]
            raise MdhInputError(
                f"{path}: row {lines[j]}: target {target[j]!r} appears twice in frame {frame[j]} "
                f"of camera {camera[j]!r} (also row {lines[i]})")
    return Tracks(frame, camera, target, uv, quality, str(path))


def write_tracks(path, tracks):
    """Write :class:`Tracks`, with a ``quality`` column when any quality is known."""
    has_q = np.isfinite(tracks.quality).any()
    order = np.lexsort((tracks.target, tracks.camera, tracks.frame))
    with atomic_write(path) as f:
        f.write(",".join(TRACK_COLUMNS + (("quality",) if has_q else ())) + "\n")
        for i in order:
            row = f"{tracks.frame[i]},{tracks.camera[i]},{tracks.target[i]},{_fmt(tracks.uv_px[i, 0])},{_fmt(tracks.uv_px[i, 1])}"
            if has_q:
                row += f",{_fmt(tracks.quality[i])}"
            f.write(row + "\n")


# ----------------------------------------------------------------------------- poses
@dataclass(frozen=True)
class PoseTrack:
    """Per-frame pose ``T_car_from_<name>`` of one body (or camera).

    Attributes
    ----------
    name : str
        Body name (poses table) or camera id (cameras table).
    frame : ndarray of int, shape (F,)
    T_car_from_body : ndarray, shape (F, 4, 4)
    time_ms : ndarray, shape (F,)
    extra : dict str -> ndarray (F,)
        Extra numeric columns (e.g. ``rms_px``, ``sigma_mm``, ``sigma_deg``) and the optional
        string column ``status`` (:data:`POSE_STATUSES`; a file without it reads without it).
    """

    name: str
    frame: np.ndarray
    T_car_from_body: np.ndarray
    time_ms: np.ndarray
    extra: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.frame)


def _read_pose_rows(path, key, columns, what):
    cols, lines = _read_rows(path, columns, what)
    frame = _ints(path, cols, "frame", lines)
    names = _strings(path, cols, key, lines)
    q = np.column_stack([_floats(path, cols, c, lines) for c in ("qw", "qx", "qy", "qz")]) if len(lines) else np.zeros((0, 4))
    xyz = np.column_stack([_floats(path, cols, c, lines, limit=MAX_ABS_COORD) for c in "xyz"]) \
        if len(lines) else np.zeros((0, 3))
    norm = np.linalg.norm(q, axis=1)
    bad = np.flatnonzero(np.abs(norm - 1.0) > QUATERNION_NORM_TOL * 100)
    if len(bad):
        i = bad[0]
        raise MdhInputError(f"{path}: row {lines[i]}: quaternion norm is {norm[i]:.6g}, a unit quaternion is needed")
    time_ms = _floats(path, cols, "time_ms", lines) if "time_ms" in cols else np.full(len(lines), np.nan)
    fixed = set(columns) | {"time_ms"}
    extra_names = [c for c in cols if c not in fixed]
    out = {}
    for name in dict.fromkeys(names):
        m = names == name
        order = np.argsort(frame[m], kind="stable")
        fr = frame[m][order]
        dup = np.flatnonzero(np.diff(fr) == 0)
        if len(dup):
            raise MdhInputError(f"{path}: {key} {name!r} has two rows for frame {fr[dup[0]]}")
        extra = {}
        for c in extra_names:
            if c == STATUS_COLUMN:
                extra[c] = _statuses(path, np.asarray(cols[c], dtype=object)[m][order])
                continue
            try:
                extra[c] = np.array([float(v) if v else np.nan for v in np.asarray(cols[c], dtype=object)[m][order]])
            except ValueError:
                continue  # a non-numeric extra column is kept out, not an error
        T = transform_from_quat_xyz(q[m][order], xyz[m][order])
        out[str(name)] = PoseTrack(str(name), fr, T, time_ms[m][order], extra)
    return out


#: The optional ``status`` column of poses (and distances) tables, and its values (docs/contract.md):
#: ``ok``; ``suspect`` (kept, flagged); ``rejected`` (kept for inspection, left out of minima and
#: pictures); ``filled`` (bridged over a gap where the case asks for it).
STATUS_COLUMN = "status"
POSE_STATUSES = ("ok", "suspect", "rejected", "filled")


def _statuses(path, values):
    """A ``status`` column as an array of str; an empty cell is ``ok``, anything else unknown is an error."""
    out = np.array([str(v).strip() or "ok" for v in values], dtype=object)
    bad = sorted(set(out) - set(POSE_STATUSES))
    if bad:
        raise MdhInputError(f"{path}: status {bad[0]!r}; use one of {', '.join(POSE_STATUSES)}")
    return out


def status_of(track_or_rows):
    """The ``status`` per row (ndarray of str) of a :class:`PoseTrack` or :class:`DistanceRows`;
    all ``ok`` when it has none (files written before the column existed)."""
    st = track_or_rows.extra.get(STATUS_COLUMN) if isinstance(track_or_rows, PoseTrack) \
        else getattr(track_or_rows, "status", None)
    if st is None:
        return np.full(len(track_or_rows), "ok", dtype=object)
    return np.asarray(st, dtype=object)


def read_poses(path):
    """Read a poses table: dict body -> :class:`PoseTrack` (frames sorted)."""
    return _read_pose_rows(path, "body", POSE_COLUMNS, "poses")


def read_camera_poses(path):
    """Read a cameras table (``T_car_from_cam`` per frame): dict camera -> :class:`PoseTrack`."""
    return _read_pose_rows(path, "camera", CAMERA_POSE_COLUMNS, "cameras")


def _pose_lines(track, with_time, extra_cols):
    q, xyz = quat_xyz_from_transform(track.T_car_from_body)
    for i in range(len(track.frame)):
        head = f"{track.frame[i]}," + (f"{_fmt(track.time_ms[i])}," if with_time else "")
        vals = [*q[i], *xyz[i]] + [track.extra.get(c, np.full(len(track.frame), np.nan))[i] for c in extra_cols]
        yield head, ",".join(v if isinstance(v, str) else _fmt(v) for v in vals)


def write_poses(path, tracks, extra_cols=()):
    """Write :class:`PoseTrack` s as ``frame,time_ms,body,qw,qx,qy,qz,x,y,z[,extra...]``."""
    with atomic_write(path) as f:
        f.write(",".join(POSE_COLUMNS + tuple(extra_cols)) + "\n")
        for tr in tracks:
            for head, rest in _pose_lines(tr, True, extra_cols):
                f.write(f"{head}{tr.name},{rest}\n")


def write_camera_poses(path, tracks, extra_cols=()):
    """Write per-frame ``T_car_from_cam`` as ``frame,camera,qw,qx,qy,qz,x,y,z[,extra...]``."""
    with atomic_write(path) as f:
        f.write(",".join(CAMERA_POSE_COLUMNS + tuple(extra_cols)) + "\n")
        for tr in tracks:
            for head, rest in _pose_lines(tr, False, extra_cols):
                f.write(f"{head}{tr.name},{rest}\n")


# ----------------------------------------------------------------------------- distances
@dataclass(frozen=True)
class DistanceRows:
    """Per-frame minimum distances between a body's mesh and objects' meshes (car frame).

    Attributes
    ----------
    frame : ndarray of int, shape (N,)
    time_ms : ndarray, shape (N,)
    body, object : ndarray of str (object), shape (N,)
    distance_mm : ndarray, shape (N,)  (negative: penetration depth)
    body_xyz_mm, object_xyz_mm : ndarray, shape (N, 3)  closest points in ``car``
    status : ndarray of str, shape (N,), optional
        The pose's ``status`` (:data:`POSE_STATUSES`) in that frame; None: all ``ok``. Written as
        an extra column ``status`` when any row is not ``ok``.
    """

    frame: np.ndarray
    time_ms: np.ndarray
    body: np.ndarray
    object: np.ndarray
    distance_mm: np.ndarray
    body_xyz_mm: np.ndarray
    object_xyz_mm: np.ndarray
    status: np.ndarray | None = None

    def __len__(self):
        return len(self.frame)


def write_distances(path, rows):
    """Write :class:`DistanceRows` in the contract's column order (then ``status``, when any row
    is not ``ok``: files of cases without flagged frames stay as they were)."""
    st = status_of(rows)
    with_status = bool(np.any(st != "ok"))
    with atomic_write(path) as f:
        f.write(",".join(DISTANCE_COLUMNS + ((STATUS_COLUMN,) if with_status else ())) + "\n")
        for i in range(len(rows)):
            vals = [rows.distance_mm[i], *rows.body_xyz_mm[i], *rows.object_xyz_mm[i]]
            f.write(
                f"{rows.frame[i]},{_fmt(rows.time_ms[i])},{rows.body[i]},{rows.object[i]},"
                + ",".join(_fmt(v) for v in vals) + (f",{st[i]}" if with_status else "") + "\n"
            )


def read_distances(path):
    """Read a distances table into :class:`DistanceRows`."""
    cols, lines = _read_rows(path, DISTANCE_COLUMNS, "distances")
    f = lambda c: _floats(path, cols, c, lines)  # noqa: E731
    n = len(lines)
    stack = lambda names: np.column_stack([f(c) for c in names]) if n else np.zeros((0, 3))  # noqa: E731
    return DistanceRows(
        _ints(path, cols, "frame", lines), f("time_ms"),
        _strings(path, cols, "body", lines), _strings(path, cols, "object", lines),
        f("distance_mm"), stack(("body_x", "body_y", "body_z")), stack(("object_x", "object_y", "object_z")),
        _statuses(path, cols[STATUS_COLUMN]) if STATUS_COLUMN in cols else None,
    )
