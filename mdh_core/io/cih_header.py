"""Photron camera information header reader: text ``.cih`` and XML ``.cihx``.

Why a hand-written reader: the Python reader of these headers, pyMRAW (GPL-3), imports numba
for its frame unpacking (numba + llvmlite are ~210 MB and write cache files into site-packages
on first use) and xmltodict; mdh reads the MRAW pixels itself and needs a dozen header fields,
which the standard library (``xml.etree``, string splitting) reads directly.

Formats (Photron FASTCAM Viewer file descriptions; field names as read by pyMRAW 0.33
``get_cih``):

* ``.cih``: text lines ``Key : Value`` (``Image Width : 1024``, ``Record Rate(fps) : 50000``,
  ``Shutter Speed(s) : 1/50000``); the first occurrence of a key is used.
* ``.cihx``: an XML document ``<cih>...</cih>`` (``imageDataInfo/resolution/width``,
  ``recordInfo/recordRate``...), possibly with binary blocks before ``<?xml`` and after
  ``</cih>``.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

from mdh_core.errors import MdhInputError

#: Default ``EffectiveBit Side`` (significant bits in the low bits of a 16-bit word).
DEFAULT_EFFECTIVE_SIDE = "Lower"
#: Default ``File Format`` when a text .cih does not say.
DEFAULT_FILE_FORMAT = "MRAW"
#: ``Shutter Speed(s)`` written as a fraction of a second, ``1/50000``.
_FRACTION_S = re.compile(r"1\s*/\s*([0-9.]+)")
#: Microseconds per second and nanoseconds per microsecond.
_US_PER_S = 1e6
_NS_PER_US = 1000.0


@dataclass(frozen=True)
class CihHeader:
    """The fields of a Photron header that mdh uses.

    Attributes
    ----------
    path : Path
        The header file.
    width, height : int
        Image size, px.
    n_frames : int
        Frames in the .mraw file (``Total Frame`` / ``frameInfo/totalFrame``).
    color_bit : int
        Bits per stored sample in the .mraw (8, 12, 16) (``Color Bit``).
    effective_bit_depth : int
        Significant bits per sample (``EffectiveBit Depth``).
    effective_bit_side : str
        ``"Lower"`` or ``"Higher"``: where the significant bits sit in a 16-bit sample.
    file_format : str
        ``"MRAW"``, ``"TIFF"``...
    fps : float
        Record rate, frames/s.
    exposure_us : float or None
        Shutter time, us (``shutterSpeedNsec``, else ``1 / shutterSpeed``).
    start_frame : int or None
        Number of frame 0 relative to the trigger image 0.
    camera_type : str or None
        Camera model (``Camera Type`` / ``deviceInfo/deviceName``).
    camera_serial : str or None
    colour_type : str or None
        ``"Mono"``, ``"Raw"``, ``"Color"`` as written.
    saved : str or None
        Date and time the file was saved, as written.
    firmware : str or None
    recorded_frames : int or None
        Frames recorded by the camera (``Original Total Frame`` / ``recordedFrame``).
    fields : dict
        Text .cih only: every ``Key : Value`` line (str -> str).
    """

    path: Path
    width: int
    height: int
    n_frames: int
    color_bit: int
    effective_bit_depth: int
    effective_bit_side: str
    file_format: str
    fps: float
    exposure_us: float | None
    start_frame: int | None
    camera_type: str | None
    camera_serial: str | None
    colour_type: str | None
    saved: str | None
    firmware: str | None
    recorded_frames: int | None
    fields: dict = field(default_factory=dict)


def read_cih_header(path) -> CihHeader:
    """Read a ``.cih`` (text) or ``.cihx`` (XML) Photron header.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    header : CihHeader

    Raises
    ------
    MdhInputError
        One line naming the file: unreadable, not XML, a required field missing or not a
        number.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MdhInputError(f"{path}: cannot read the MRAW header ({exc.strerror or exc})") from None
    if path.suffix.lower() == ".cihx":
        return _from_cihx(path, data)
    return _from_cih(path, data.decode("utf-8", errors="ignore"))


def _number(text, what, path, kind=float, required=False):
    """``kind(text)``; None for a missing optional field, MdhInputError otherwise."""
    if text is None:
        if required:
            raise MdhInputError(f"{path}: MRAW header lacks the field {what}")
        return None
    try:
        return kind(text)
    except ValueError:
        raise MdhInputError(f"{path}: header field {what} is {text!r}, not a number") from None


def _xml_value(root, *paths):
    """Text of the first of ``paths`` (ElementTree paths) present and non-empty, else None."""
    for p in paths:
        el = root.find(p)
        if el is not None and el.text and el.text.strip():
            return el.text.strip()
    return None


def _from_cihx(path: Path, data: bytes) -> CihHeader:
    start = data.find(b"<?xml")
    if start < 0:
        start = data.find(b"<cih")
    end = data.find(b"</cih>", max(start, 0))  # binary data may follow the XML
    if start < 0 or end < 0:
        raise MdhInputError(f"{path}: not a .cihx header (no <cih> ... </cih> XML document)")
    try:
        root = ET.fromstring(data[start:end + len(b"</cih>")])
    except ET.ParseError as exc:
        raise MdhInputError(f"{path}: the .cihx header is not valid XML ({exc})") from None

    def get(xpath, kind=str, required=False):
        text = _xml_value(root, xpath)
        return text if kind is str else _number(text, xpath, path, kind, required)

    ns = get("recordInfo/shutterSpeedNsec", float)
    per_s = get("recordInfo/shutterSpeed", float)
    color_bit = get("imageDataInfo/colorInfo/bit", int, True)
    date = " ".join(filter(None, (get("fileInfo/date"), get("fileInfo/time"))))
    return CihHeader(
        path=path,
        width=get("imageDataInfo/resolution/width", int, True),
        height=get("imageDataInfo/resolution/height", int, True),
        n_frames=get("frameInfo/totalFrame", int, True),
        color_bit=color_bit,
        effective_bit_depth=get("imageDataInfo/effectiveBit/depth", int) or color_bit,
        effective_bit_side=get("imageDataInfo/effectiveBit/side") or DEFAULT_EFFECTIVE_SIDE,
        file_format=get("imageFileInfo/fileFormat") or DEFAULT_FILE_FORMAT,
        fps=get("recordInfo/recordRate", float, True),
        exposure_us=ns / _NS_PER_US if ns else (_US_PER_S / per_s if per_s else None),
        start_frame=get("frameInfo/startFrame", int),
        camera_type=get("deviceInfo/deviceName"),
        camera_serial=_xml_value(root, ".//serialNo", ".//serialNumber", ".//cameraSerialNo"),
        colour_type=get("imageDataInfo/colorInfo/type"),
        saved=date or None,
        firmware=_xml_value(root, "deviceInfo/firmware", "deviceInfo/firmWare"),
        recorded_frames=get("frameInfo/recordedFrame", int),
    )


def _shutter_us(text, path):
    """Exposure in us from a .cih ``Shutter Speed(s)`` value ``1/50000`` (or seconds)."""
    if text is None:
        return None
    m = _FRACTION_S.fullmatch(text)
    if m:
        return _US_PER_S / _number(m.group(1), "Shutter Speed(s)", path)
    return _number(text, "Shutter Speed(s)", path) * _US_PER_S


def _from_cih(path: Path, text: str) -> CihHeader:
    lines = {}
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() and key.strip() not in lines:
            lines[key.strip()] = value.strip()
    if "Image Width" not in lines and "Total Frame" not in lines:
        raise MdhInputError(f"{path}: not a .cih header (no 'Image Width :' or 'Total Frame :' line)")

    def num(key, kind, required=False):
        return _number(lines.get(key), key, path, kind, required)

    color_bit = num("Color Bit", int, True)
    date = " ".join(filter(None, (lines.get("Date"), lines.get("Time"))))
    return CihHeader(
        path=path, width=num("Image Width", int, True), height=num("Image Height", int, True),
        n_frames=num("Total Frame", int, True), color_bit=color_bit,
        effective_bit_depth=num("EffectiveBit Depth", int) or color_bit,
        effective_bit_side=lines.get("EffectiveBit Side") or DEFAULT_EFFECTIVE_SIDE,
        file_format=lines.get("File Format") or DEFAULT_FILE_FORMAT,
        fps=num("Record Rate(fps)", float, True),
        exposure_us=_shutter_us(lines.get("Shutter Speed(s)"), path),
        start_frame=num("Start Frame", int),
        camera_type=lines.get("Camera Type") or None,
        camera_serial=lines.get("Camera Serial No") or lines.get("Serial No") or None,
        colour_type=lines.get("Color Type") or None,
        saved=date or None, firmware=lines.get("Firmware Version") or None,
        recorded_frames=num("Original Total Frame", int), fields=lines,
    )
