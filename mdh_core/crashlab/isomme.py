"""ISO-MME (ISO/TS 13499) export of MDH results, import of sensor channels, ``mdh compare``.

Test folder layout (ISO/TS 13499 RED A)::

    <out_dir>/<test>/<test>.mme            test information, "Name      :value" lines
    <out_dir>/<test>/Channel/<test>.chn    channel list: Number of channels, Name of channel 001 ...
    <out_dir>/<test>/Channel/<test>.001    channel file: header lines, then one value per line

Header lines are ``name`` padded to 28 characters, ``:``, value; ``NOVALUE`` marks a missing
value (also a missing sample). Times are in seconds ("Time of first sample", "Sampling
interval"); the time axis is implicit (uniform).

Channel codes (ISO/TS 13499 RED B 1.6.2, as tabulated in pyisomme 1.1.0
``pyisomme/channel_codes.xml``): 16 characters ::

    [0]  test object      1 = vehicle 1, S = sled, D = dummy ...
    [1]  position         1 = front left (driver, LHD), 3 = front right ...
    [2:6]  main location  HEAD, ...
    [6:8]  fine location 1   CG = centre of gravity, 00 = not defined
    [8:10] fine location 2   00, or 01..99 numbered
    [10:12] fine location 3  dummy type: H3 (Hybrid III 50th), HF, TH (THOR) ..., 00
    [12:14] physical dimension  DS displacement, VD velocity differentiated from displacement,
                                AC acceleration, AV angular velocity, DC distance between two points
    [14] direction        X, Y, Z (SAE J211 sign convention), R resultant; 1, 2, 3 = other convention
    [15] filter class     0 unfiltered, A CFC 1000, B CFC 600, C CFC 180, D CFC 60, S special,
                          V data from film (video) analysis

Choices for film-derived channels (documented in docs/crashlab.md): the filter class is ``V``
("data from film (video) analysis"), so that film channels never take the code of a sensor
channel in the same test, and the CFC applied is stated in the channel file's "Channel
frequency class" (``NOVALUE`` when unfiltered); ``filter_class="cfc"`` uses the CFC letters
(A/B/C/D, S custom, 0 unfiltered) instead. The head point is fine location 1 ``CG`` when it is
the head-frame origin (the head's centre of gravity), else ``00`` with the point in the channel
name. The MDH minimum distance has no dedicated code: it is coded as the distance (``DC``,
resultant ``R``) of the HEAD, fine location 2 numbering the objects ``01``.. in case order, the
object named in "Name of the channel". Units are the RED B default SI units: m, m/s,
m/(s*s), rad/s.
"""

from __future__ import annotations

import fnmatch
import math
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from mdh_core.errors import MdhInputError

__all__ = [
    "IsoChannel",
    "channel_code",
    "filter_class_letter",
    "kinematics_channels",
    "distance_channels",
    "export_isomme",
    "read_isomme_channels",
    "to_m_s2",
    "align_by_xcorr",
    "compare_film_sensor",
]

# --- named constants and tolerances, with their units ---------------------------------
#: ISO-MME data format edition written.
DATA_FORMAT_EDITION = "1.6"
#: Width of the descriptor name in ISO-MME header lines (characters).
HEADER_NAME_WIDTH = 28
NOVALUE = "NOVALUE"
#: Filter-class letters of the standard classes (ISO/TS 13499 RED B).
CFC_LETTERS = {1000: "A", 600: "B", 180: "C", 60: "D"}
#: Letter of film-derived channels (RED B: "Data from film (video) analysis").
FILM_FILTER_LETTER = "V"
#: Standard gravity (m/s^2), for channels in g.
G0_M_S2 = 9.80665
#: ``mdh compare``: default search range of the film-to-sensor time offset (ms).
MAX_LAG_MS = 50.0
#: ``mdh compare``: the offset is searched on a grid this many times finer than the film period.
LAG_OVERSAMPLING = 20

_CODE_RE = re.compile(r"^[0-9A-Z]{16}$")


@dataclass(frozen=True)
class IsoChannel:
    """One ISO-MME channel: uniformly sampled values with their code and unit.

    Attributes
    ----------
    code : str
        16-character channel code.
    name : str
        "Name of the channel".
    unit : str
        ISO-MME unit spelling, e.g. ``m``, ``m/s``, ``m/(s*s)``, ``rad/s``, ``g``.
    time_first_s : float
        Time of the first sample (s).
    dt_s : float
        Sampling interval (s).
    values : ndarray, shape (N,)
        NaN for a missing sample (written as NOVALUE).
    cfc : float or None
        Channel frequency class applied (Hz), None if unfiltered.
    data_source : str
    info : dict
        Other header descriptors (read: everything in the file).
    """

    code: str
    name: str
    unit: str
    time_first_s: float
    dt_s: float
    values: np.ndarray
    cfc: float | None = None
    data_source: str = "film analysis"
    info: dict = field(default_factory=dict)

    def time_s(self):
        """Time of every sample (s), shape (N,)."""
        return self.time_first_s + self.dt_s * np.arange(len(self.values))


# ----------------------------------------------------------------------------- codes
def filter_class_letter(cfc, film=True):
    """Filter-class letter: ``V`` for film data; else A/B/C/D, ``S`` custom, ``0`` unfiltered."""
    if film:
        return FILM_FILTER_LETTER
    if cfc is None:
        return "0"
    for k, letter in CFC_LETTERS.items():
        if abs(float(cfc) - k) < 1e-9:
            return letter
    return "S"


def channel_code(main_location, dimension, direction, filter_class, test_object="1", position="1",
                 fine1="00", fine2="00", dummy="00"):
    """Assemble and check a 16-character ISO-MME channel code.

    Parameters
    ----------
    main_location : str, 4 characters (e.g. ``HEAD``)
    dimension : str, 2 characters (``DS``, ``VD``, ``AC``, ``AV``, ``DC`` ...)
    direction : str, 1 character (``X``, ``Y``, ``Z``, ``R``)
    filter_class : str, 1 character
    test_object, position : str, 1 character each (default vehicle 1, front left)
    fine1, fine2, dummy : str, 2 characters each (fine locations 1, 2, 3)

    Returns
    -------
    code : str

    Raises
    ------
    MdhInputError
        A part of the wrong length or with characters other than digits and capitals.
    """
    parts = [("test object", test_object, 1), ("position", position, 1), ("main location", main_location, 4),
             ("fine location 1", fine1, 2), ("fine location 2", fine2, 2), ("fine location 3 (dummy)", dummy, 2),
             ("physical dimension", dimension, 2), ("direction", direction, 1), ("filter class", filter_class, 1)]
    for what, value, n in parts:
        if not isinstance(value, str) or len(value) != n or not re.fullmatch(r"[0-9A-Z]+", value):
            raise MdhInputError(f"ISO-MME channel code: {what} {value!r} must be {n} digit(s)/capital letter(s)")
    return "".join(p[1] for p in parts)


def _point_fine1(point_head_mm):
    return "CG" if np.allclose(point_head_mm, 0.0) else "00"


def kinematics_channels(table, test_object="1", position="1", dummy="00", filter_class="video"):
    """ISO-MME channels of a :func:`mdh_core.crashlab.kinematics.kinematics_table`.

    Head-point displacement (DS, m, car frame, from the first sample), velocity (VD, m/s, car
    frame), acceleration (AC, m/(s*s), head frame, as a head accelerometer, and resultant) and
    angular velocity (AV, rad/s, head frame, and resultant).

    Parameters
    ----------
    table : dict str -> ndarray
        One body, consecutive or gapped frames (gaps become NOVALUE samples).
    test_object, position, dummy : str
        Code parts (see :func:`channel_code`).
    filter_class : {"video", "cfc"}
        ``V`` for every channel, or the CFC letter.

    Returns
    -------
    list of IsoChannel
    """
    frame = np.asarray(table["frame"], dtype=np.int64)
    t_ms = np.asarray(table["time_ms"], dtype=float)
    if len(frame) < 2:
        raise MdhInputError("ISO-MME export: at least 2 frames of kinematics are needed")
    dt_ms = float(np.median(np.diff(t_ms) / np.diff(frame)))
    full = np.arange(frame[0], frame[-1] + 1)
    idx = frame - frame[0]
    cfc_v = float(table["cfc_hz"][0])
    cfc = None if not math.isfinite(cfc_v) else cfc_v
    letter = filter_class_letter(cfc, film=(filter_class == "video"))
    p = [float(table[f"point_{a}_head_mm"][0]) for a in "xyz"]
    fine1 = _point_fine1(p)
    where = "head CG" if fine1 == "CG" else f"head point ({p[0]:g}, {p[1]:g}, {p[2]:g}) mm"
    specs = []
    for a in "xyz":
        A = a.upper()
        specs += [("DS", A, f"d{a}_car_mm", 1e-3, "m", f"Film {where} displacement {A} (car frame)"),
                  ("VD", A, f"v{a}_car_m_s", 1.0, "m/s", f"Film {where} velocity {A} (car frame)"),
                  ("AC", A, f"a{a}_head_m_s2", 1.0, "m/(s*s)", f"Film {where} acceleration {A} (head frame)"),
                  ("AV", A, f"w{a}_head_deg_s", math.pi / 180.0, "rad/s", f"Film head angular velocity {A} (head frame)")]
    specs += [("AC", "R", "a_res_m_s2", 1.0, "m/(s*s)", f"Film {where} resultant acceleration"),
              ("AV", "R", "w_res_deg_s", math.pi / 180.0, "rad/s", "Film head resultant angular velocity")]
    out = []
    for dim, direc, col, scale, unit, name in specs:
        vals = np.full(len(full), np.nan)
        vals[idx] = np.asarray(table[col], dtype=float) * scale
        f1 = "00" if dim == "AV" else fine1
        code = channel_code("HEAD", dim, direc, letter, test_object, position, f1, "00", dummy)
        out.append(IsoChannel(code, name, unit, t_ms[0] / 1000.0, dt_ms / 1000.0, vals, cfc))
    return out


def distance_channels(rows, fps, first_frame_time_ms=0.0, cfc=None, objects=None, test_object="1",
                      position="1", dummy="00", filter_class="video"):
    """ISO-MME channels of the minimum head-object distances (DC, m).

    Parameters
    ----------
    rows : mdh_core.io.tables.DistanceRows
    fps : float
        Frame rate (for the implicit time axis).
    first_frame_time_ms : float
    cfc : float or None
        The class the distances were filtered with (stated in the channel).
    objects : sequence of str, optional
        Object order that numbers fine location 2 (default: order of first appearance).
    test_object, position, dummy, filter_class
        As :func:`kinematics_channels`.

    Returns
    -------
    list of IsoChannel
        One per (body, object); a body other than ``head`` keeps main location ``HEAD`` only if it
        is named head, else the channel is refused (no code for it). Frames whose pose is
        ``rejected`` are NOVALUE samples (a pair with only rejected frames has no channel); ``filled``
        frames are written (ISO-MME has no per-sample flag: ``summary.json`` lists them).
    """
    objects = list(objects) if objects is not None else list(dict.fromkeys(rows.object))
    if len(objects) > 99:
        raise MdhInputError(f"ISO-MME export: {len(objects)} objects, at most 99 can be numbered")
    from mdh_core.io.tables import status_of

    letter = filter_class_letter(cfc, film=(filter_class == "video"))
    status = status_of(rows)
    out = []
    for body, obj in dict.fromkeys(zip(rows.body, rows.object)):
        if str(body) != "head":
            raise MdhInputError(f"ISO-MME export: body {body!r} has no channel code (only the head is coded)")
        # rejected poses give no sample (NOVALUE); filled ones are kept, as in kinematics.csv
        m = (rows.body == body) & (rows.object == obj) & (status != "rejected")
        if not m.any():
            continue
        fr = rows.frame[m]
        full = np.arange(fr.min(), fr.max() + 1)
        vals = np.full(len(full), np.nan)
        vals[fr - fr.min()] = rows.distance_mm[m] * 1e-3
        k = objects.index(obj) + 1
        code = channel_code("HEAD", "DC", "R", letter, test_object, position, "00", f"{k:02d}", dummy)
        t0 = (first_frame_time_ms + fr.min() * 1000.0 / fps) / 1000.0
        out.append(IsoChannel(code, f"Minimum distance head to {obj}", "m", t0, 1.0 / fps, vals, cfc))
    return out


# ----------------------------------------------------------------------------- writing
def _fmt_value(v):
    if v is None:
        return NOVALUE
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.9E}" if math.isfinite(v) else NOVALUE
    return str(v)


def _header(items):
    return "".join(f"{name:<{HEADER_NAME_WIDTH}}:{_fmt_value(value)}\n" for name, value in items)


def _channel_text(ch, test_object_number):
    vals = np.asarray(ch.values, dtype=float)
    finite = np.isfinite(vals)
    t = ch.time_s()
    items = [
        ("Name of the channel", ch.name),
        ("Laboratory channel code", ch.code),
        ("Customer channel code", ch.code),
        ("Channel code", ch.code),
        ("Test object number", test_object_number),
        ("Data source", ch.data_source),
        ("Location", ch.code[2:12]),
        ("Dimension", ch.code[12:14]),
        ("Direction", ch.code[14]),
        ("Channel frequency class", None if ch.cfc is None else f"{ch.cfc:g}"),
        ("Unit", ch.unit),
        ("Reference system", "SAE J211 (x forward, y right, z down)"),
        ("Reference channel", "implicit"),
        ("Time of first sample", float(ch.time_first_s)),
        ("Sampling interval", float(ch.dt_s)),
        ("Number of samples", len(vals)),
        ("First global maximum value", float(np.nanmax(vals)) if finite.any() else None),
        ("Time of maximum value", float(t[np.nanargmax(vals)]) if finite.any() else None),
        ("First global minimum value", float(np.nanmin(vals)) if finite.any() else None),
        ("Time of minimum value", float(t[np.nanargmin(vals)]) if finite.any() else None),
        ("Data status", "ok"),
    ]
    items += [(k, v) for k, v in ch.info.items() if k not in dict(items)]
    body = "".join((f"{v:.9E}" if math.isfinite(v) else NOVALUE) + "\n" for v in vals)
    return _header(items) + body


def export_isomme(out_dir, test_number, channels, lab_name="mdh", title="MDH film analysis",
                  customer_name=None, timestamp=None):
    """Write channels as an ISO-MME test folder ``out_dir/test_number``, atomically.

    Parameters
    ----------
    out_dir : path-like
        Parent folder (created if needed).
    test_number : str
        Test number: the folder and file stem (letters, digits, ``-``, ``_``).
    channels : sequence of IsoChannel
        Codes must be unique.
    lab_name, title, customer_name : str
        Test information (.mme).
    timestamp : str, optional
        Default: now (UTC), ``YYYY-MM-DD HH:MM:SS``.

    Returns
    -------
    test_dir : Path

    Raises
    ------
    MdhInputError
        Bad test number, no channels, a bad or duplicate code.

    Notes
    -----
    The folder is written beside its final name and renamed into place; an existing folder of
    the same name is replaced.
    """
    if not re.fullmatch(r"[A-Za-z0-9_-]+", str(test_number)):
        raise MdhInputError(f"ISO-MME export: test number {test_number!r} may hold only letters, digits, - and _")
    if not channels:
        raise MdhInputError("ISO-MME export: no channels to write")
    seen = set()
    for ch in channels:
        if not _CODE_RE.match(ch.code):
            raise MdhInputError(f"ISO-MME export: channel code {ch.code!r} is not 16 digits/capitals")
        if ch.code in seen:
            raise MdhInputError(f"ISO-MME export: channel code {ch.code} appears twice")
        seen.add(ch.code)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    final = out_dir / test_number
    from mdh_core.io.tables import output_mode, temp_prefix

    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(test_number), dir=out_dir))
    try:
        os.chmod(tmp, output_mode(directory=True))  # mkdtemp makes 0700: the folder is an output
        stamp = timestamp or datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
        n_objects = len({ch.code[0] for ch in channels})
        mme = _header([
            ("Data format edition number", DATA_FORMAT_EDITION),
            ("Laboratory name", lab_name),
            ("Laboratory test ref. number", test_number),
            ("Customer name", customer_name),
            ("Title", title),
            ("Timestamp", stamp),
            ("Type of the test", None),
            ("Number of test objects", n_objects),
            ("Comments", "film analysis by mdh; units SI; SAE J211 sign convention"),
        ])
        (tmp / f"{test_number}.mme").write_text(mme, encoding="utf-8")
        (tmp / "Channel").mkdir()
        chn = [("Instrumentation standard", "SAE J211 / ISO 6487"), ("Number of channels", len(channels))]
        chn += [(f"Name of channel {i:03d}", f"{ch.code} / {ch.name}") for i, ch in enumerate(channels, 1)]
        (tmp / "Channel" / f"{test_number}.chn").write_text(_header(chn), encoding="utf-8")
        for i, ch in enumerate(channels, 1):
            text = _channel_text(ch, ch.code[0])
            (tmp / "Channel" / f"{test_number}.{i:03d}").write_text(text, encoding="utf-8")
        if final.exists():
            old = Path(tempfile.mkdtemp(prefix=temp_prefix(f"{test_number}.old"), dir=out_dir))
            os.replace(final, old / test_number)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


# ----------------------------------------------------------------------------- reading
_LINE_RE = re.compile(r"^([^:]*[^:\s])\s*:(.*)$")


def _parse_header(text, path):
    info, lines = {}, text.splitlines()
    for i, raw in enumerate(lines):
        line = raw.strip()
        if not line:
            continue
        m = _LINE_RE.match(line)
        if m is None:
            return info, lines[i:]
        info.setdefault(m.group(1).strip(), m.group(2).strip())
    return info, []


def _number(info, key, path, required=True):
    v = info.get(key)
    if v is None or v == NOVALUE:
        if required:
            raise MdhInputError(f"{path}: descriptor {key!r} is missing")
        return None
    try:
        return float(v)
    except ValueError:
        raise MdhInputError(f"{path}: descriptor {key!r} = {v!r} is not a number")


def _find_mme(path):
    path = Path(path)
    if path.is_file() and path.suffix.lower() == ".mme":
        return path
    if path.is_dir():
        found = sorted(p for p in path.iterdir() if p.suffix.lower() == ".mme")
        if len(found) == 1:
            return found[0]
        if len(found) > 1:
            raise MdhInputError(f"{path}: several .mme files ({', '.join(p.name for p in found)}); name one")
    raise MdhInputError(f"{path}: not an ISO-MME test (no .mme file)")


def read_isomme_channels(path, codes):
    """Read channels of an ISO-MME test by code.

    Parameters
    ----------
    path : path-like
        The test folder or its ``.mme`` file.
    codes : sequence of str
        Channel codes; ``?`` matches any one character (each pattern must match one channel).

    Returns
    -------
    dict str -> IsoChannel
        Keyed by the pattern given; ``values`` as in the file (unit in ``unit``), NOVALUE as NaN.

    Raises
    ------
    MdhInputError
        No test, no .chn, a code matching no channel or several, malformed channel data.
    """
    mme = _find_mme(path)
    chan_dir = next((p for p in mme.parent.iterdir() if p.is_dir() and p.name.lower() == "channel"), None)
    if chan_dir is None:
        raise MdhInputError(f"{mme.parent}: no Channel folder")
    chn = next((p for p in chan_dir.iterdir() if p.suffix.lower() == ".chn"), None)
    if chn is None:
        raise MdhInputError(f"{chan_dir}: no .chn channel list")
    chn_info, _ = _parse_header(chn.read_text(encoding="utf-8", errors="replace"), chn)
    listing = {}
    for key, val in chn_info.items():
        m = re.fullmatch(r"Name of channel (\d+)", key)
        if m:
            listing[m.group(1)] = val.split()[0].split("/")[0].strip()
    stem = chn.stem
    out = {}
    for pattern in codes:
        hits = [(num, c) for num, c in listing.items() if fnmatch.fnmatchcase(c.upper(), str(pattern).upper())]
        if not hits:
            raise MdhInputError(f"{chn}: no channel matches code {pattern}")
        if len(hits) > 1:
            raise MdhInputError(f"{chn}: code {pattern} matches {len(hits)} channels ({', '.join(c for _, c in hits)}); give the full code")
        num, code = hits[0]
        out[pattern] = _read_channel_file(chan_dir / f"{stem}.{num}", code)
    return out


def _read_channel_file(path, code):
    if not path.is_file():
        alt = [p for p in path.parent.iterdir() if p.name.lower() == path.name.lower()]
        if not alt:
            raise MdhInputError(f"{path}: channel file of {code} not found")
        path = alt[0]
    info, data_lines = _parse_header(path.read_text(encoding="utf-8", errors="replace"), path)
    vals = []
    for k, line in enumerate(data_lines):
        s = line.strip()
        if not s:
            continue
        try:
            vals.append(np.nan if s == NOVALUE else float(s))
        except ValueError:
            raise MdhInputError(f"{path}: data line {k + 1} is not a number ({s!r})")
    dt = _number(info, "Sampling interval", path)
    if not dt > 0:
        raise MdhInputError(f"{path}: sampling interval {dt} s must be positive")
    t0 = _number(info, "Time of first sample", path, required=False) or 0.0
    cfc = _number(info, "Channel frequency class", path, required=False)
    return IsoChannel(info.get("Channel code", code), info.get("Name of the channel", ""), info.get("Unit", ""),
                      t0, dt, np.asarray(vals), cfc, info.get("Data source", ""), info)


_ACC_UNITS = {"m/(s*s)": 1.0, "m/s**2": 1.0, "m/s^2": 1.0, "m/s2": 1.0, "m/(s^2)": 1.0, "m/s/s": 1.0,
              "g": G0_M_S2, "g0": G0_M_S2, "G": G0_M_S2, "mm/(s*s)": 1e-3, "mm/s^2": 1e-3, "mm/s**2": 1e-3}


def to_m_s2(channel):
    """Values of an acceleration channel in m/s^2 (units m/(s*s) and variants, g, mm/s^2)."""
    unit = channel.unit.replace(" ", "")
    scale = _ACC_UNITS.get(unit, _ACC_UNITS.get(unit.lower()))
    if scale is None:
        raise MdhInputError(f"channel {channel.code}: unit {channel.unit!r} is not an acceleration unit mdh knows")
    return np.asarray(channel.values, dtype=float) * scale


# ----------------------------------------------------------------------------- comparison
def align_by_xcorr(t_film_ms, a_film, t_sensor_ms, a_sensor, max_lag_ms=MAX_LAG_MS, step_ms=None):
    """Time offset between two signals by normalised cross-correlation.

    Finds ``offset_ms`` maximising the correlation of ``a_film(t)`` with
    ``a_sensor(t + offset_ms)`` (sensor linearly interpolated), on a grid of ``step_ms`` refined
    by a parabola through the best three lags.

    Parameters
    ----------
    t_film_ms, a_film : array-like, shape (F,)
        NaN samples are ignored.
    t_sensor_ms, a_sensor : array-like, shape (S,)
    max_lag_ms : float
        Offsets in ``[-max_lag_ms, +max_lag_ms]`` are searched.
    step_ms : float, optional
        Grid step; default the film period / ``LAG_OVERSAMPLING``.

    Returns
    -------
    offset_ms : float
        Sensor time = film time + ``offset_ms``.
    correlation : float
        Normalised correlation at the offset (1 = identical shape).
    """
    tf = np.asarray(t_film_ms, dtype=float)
    af = np.asarray(a_film, dtype=float)
    ok = np.isfinite(af)
    tf, af = tf[ok], af[ok]
    ts = np.asarray(t_sensor_ms, dtype=float)
    as_ = np.asarray(a_sensor, dtype=float)
    oks = np.isfinite(as_)
    ts, as_ = ts[oks], as_[oks]
    if len(tf) < 4 or len(ts) < 4:
        raise MdhInputError("compare: too few valid samples to align film and sensor")
    if step_ms is None:
        step_ms = float(np.median(np.diff(tf))) / LAG_OVERSAMPLING
    lags = np.arange(-max_lag_ms, max_lag_ms + 0.5 * step_ms, step_ms)
    fa = af - af.mean()
    scores = np.full(len(lags), -np.inf)
    for i, lag in enumerate(lags):
        tt = tf + lag
        inside = (tt >= ts[0]) & (tt <= ts[-1])
        if inside.sum() < max(4, 0.5 * len(tf)):
            continue
        s = np.interp(tt[inside], ts, as_)
        f = fa[inside] - fa[inside].mean()
        s = s - s.mean()
        den = math.sqrt(float(f @ f) * float(s @ s))
        scores[i] = float(f @ s) / den if den > 0 else -np.inf
    if not np.isfinite(scores).any():
        raise MdhInputError(f"compare: film and sensor do not overlap within +/-{max_lag_ms:g} ms")
    k = int(np.argmax(scores))
    offset = float(lags[k])
    if 0 < k < len(lags) - 1 and np.all(np.isfinite(scores[k - 1:k + 2])):
        y0, y1, y2 = scores[k - 1:k + 2]
        den = y0 - 2.0 * y1 + y2
        if den < 0:
            offset += 0.5 * step_ms * (y0 - y2) / den
    return offset, float(scores[k])


#: Default channel codes of the sensor's X, Y, Z head accelerations (the HEAD 0000 AC channels).
DEFAULT_SENSOR_CODES = "??HEAD0000??ACX?,??HEAD0000??ACY?,??HEAD0000??ACZ?"


def compare_film_sensor(kinematics_path, isomme_path, out_dir, codes=DEFAULT_SENSOR_CODES, cfc="180",
                        max_lag_ms=MAX_LAG_MS, body="head"):
    """``mdh compare``: film-derived against sensor head acceleration.

    Reads the film-derived head-frame acceleration (``a?_head_m_s2``) and the sensor's X, Y, Z
    head accelerations, CFC-filters the sensor channels (``cfc``), finds the time offset by
    cross-correlating the resultant accelerations, and writes ``compare.png`` (components and
    resultant, sensor shifted onto film time) and ``compare.json`` (offset, correlation, peaks,
    RMS difference).

    Parameters
    ----------
    kinematics_path : path-like
        ``kinematics.csv`` written by mdh (head point, head-frame components).
    isomme_path : path-like
        ISO-MME test folder or ``.mme`` file with the head accelerometers.
    out_dir : path-like
        Created if needed.
    codes : str
        Comma-separated channel codes of the sensor's X, Y, Z accelerations (``?`` matches any character).
    cfc : str or float or None
        CFC class applied to the sensor channels (``"none"``: unfiltered).
    max_lag_ms : float
        Largest time offset searched.
    body : str
        Body of the kinematics table.

    Returns
    -------
    report : dict
        What ``compare.json`` holds.
    """
    import json

    from mdh_core.crashlab.cfc import cfc_filter, parse_cfc
    from mdh_core.crashlab.kinematics import read_kinematics_csv
    from mdh_core.io.tables import atomic_write

    kin = read_kinematics_csv(kinematics_path)
    m = kin["body"] == body
    if not m.any():
        raise MdhInputError(f"{kinematics_path}: no rows for body {body!r}")
    need = [f"a{a}_head_m_s2" for a in "xyz"]
    missing = [c for c in need if c not in kin]
    if missing:
        raise MdhInputError(f"{kinematics_path}: missing column(s) {', '.join(missing)}")
    t_film = kin["time_ms"][m]
    a_film = np.column_stack([kin[c][m] for c in need])
    codes = [c.strip() for c in str(codes).split(",")]
    if len(codes) != 3:
        raise MdhInputError(f"--codes {codes!r}: three codes (X, Y, Z) are needed")
    chans = read_isomme_channels(isomme_path, codes)
    cx = chans[codes[0]]
    for c in chans.values():
        if len(c.values) != len(cx.values) or abs(c.dt_s - cx.dt_s) > 1e-12 or abs(c.time_first_s - cx.time_first_s) > 1e-12:
            raise MdhInputError(f"{isomme_path}: channels {cx.code} and {c.code} have different time axes")
    a_sens = np.column_stack([to_m_s2(chans[c]) for c in codes])
    if not np.all(np.isfinite(a_sens)):
        raise MdhInputError(f"{isomme_path}: sensor channels hold NOVALUE samples")
    cfc_hz = parse_cfc(cfc)
    if cfc_hz is not None:
        a_sens = cfc_filter(a_sens, 1.0 / cx.dt_s, cfc_hz, axis=0)
    t_sens = cx.time_s() * 1000.0
    res_f = np.linalg.norm(a_film, axis=1)
    res_s = np.linalg.norm(a_sens, axis=1)
    offset, corr = align_by_xcorr(t_film, res_f, t_sens, res_s, max_lag_ms)
    a_s_on_f = np.column_stack([np.interp(t_film + offset, t_sens, a_sens[:, i], left=np.nan, right=np.nan)
                                for i in range(3)])
    diff = a_film - a_s_on_f
    ok = np.all(np.isfinite(diff), axis=1)
    rms = np.sqrt(np.nanmean(diff[ok] ** 2, axis=0)) if ok.any() else np.full(3, np.nan)
    res_s_on_f = np.linalg.norm(a_s_on_f, axis=1)
    report = {
        "offset_ms": offset, "offset_meaning": "sensor time = film time + offset_ms",
        "correlation": corr, "sensor_codes": [chans[c].code for c in codes],
        "sensor_cfc_hz": cfc_hz, "film_cfc_hz": _film_cfc(kin, m),
        "peak_resultant_film_g": float(np.nanmax(res_f)) / G0_M_S2,
        "peak_resultant_sensor_g": float(np.nanmax(res_s_on_f[ok])) / G0_M_S2 if ok.any() else None,
        "rms_difference_g": {a: float(v) / G0_M_S2 for a, v in zip("xyz", rms)},
        "rms_difference_resultant_g": float(np.sqrt(np.nanmean((res_f[ok] - res_s_on_f[ok]) ** 2))) / G0_M_S2 if ok.any() else None,
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _compare_plot(out / "compare.png", t_film, a_film, a_s_on_f, offset, report)
    with atomic_write(out / "compare.json") as f:
        json.dump(report, f, indent=2)
        f.write("\n")
    return report


def _film_cfc(kin, m):
    v = np.asarray(kin.get("cfc_hz", np.full(len(m), np.nan)), dtype=float)[m]
    v = v[np.isfinite(v)]
    return float(v[0]) if len(v) else None


def _compare_plot(path, t_ms, a_film, a_sens, offset_ms, report):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mdh_core.io.tables import atomic_output_path

    fig, axes = plt.subplots(4, 1, figsize=(8, 10), sharex=True)
    series = [(a_film[:, i], a_sens[:, i], f"a{a} head") for i, a in enumerate("xyz")]
    series.append((np.linalg.norm(a_film, axis=1), np.linalg.norm(a_sens, axis=1), "resultant"))
    for ax, (f, s, label) in zip(axes, series):
        ax.plot(t_ms, f / G0_M_S2, label=f"film (CFC {report['film_cfc_hz']:g})" if report["film_cfc_hz"] else "film")
        ax.plot(t_ms, s / G0_M_S2, label=f"sensor, shifted {offset_ms:+.2f} ms", alpha=0.8)
        ax.set_ylabel(f"{label} [g]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[0].set_title(f"film vs sensor head acceleration (correlation {report['correlation']:.3f})")
    axes[-1].set_xlabel("film time [ms]")
    fig.tight_layout()
    with atomic_output_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
