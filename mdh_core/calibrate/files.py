"""Files of ``mdh calibrate``: panel images and videos in, camera JSON, reports and pictures out.

The numerics live in :mod:`mdh_core.calibrate.panel` (chessboard / circle grid / ChArUco,
single camera and stereo) and :mod:`mdh_core.calibrate.wand` (two lit balls on a bar). This
module reads the inputs (image files, folders, videos) and writes the contract's camera JSON
(through :func:`mdh_core.geometry.camera.save_camera_json`), JSON reports with the diagnostics
(rejected views and why, per-view errors, coverage) and the coverage pictures, all atomically.
The verbs are in :mod:`mdh_core.cli.calibrate`.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np

from mdh_core.calibrate import panel as cp
from mdh_core.calibrate import wand as cw
from mdh_core.errors import MdhInputError
from mdh_core.geometry.camera import save_camera_json
from mdh_core.io.tables import atomic_output_path, atomic_write
from mdh_core.io.video import IMAGE_EXTENSIONS, VIDEO_EXTENSIONS, open_video

#: Extensions opened as videos (besides VIDEO_EXTENSIONS) in a panel image list.
_RAW_VIDEO_EXTENSIONS = (".cine", ".mraw", ".cih", ".cihx")


# --- inputs --------------------------------------------------------------------------------
def _natural_key(path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", Path(path).name)]


class ImageSource:
    """A list of calibration images from files, folders and videos, loaded one at a time.

    Parameters
    ----------
    inputs : sequence of path-like
        Image files, folders of images (all image files, natural order) and videos
        (.avi/.mp4/.mov/.mkv/.cine/.mraw: every ``every``-th frame).
    every : int
        Video frame step.

    Attributes
    ----------
    items : list of (name, loader)
        ``name`` is the file (``video#frame`` for video frames); ``loader()`` returns the image.
    """

    def __init__(self, inputs, every=1):
        if every < 1:
            raise MdhInputError(f"--every must be >= 1, got {every}")
        self.items = []
        self._readers = []
        for raw in inputs:
            self._add(Path(raw), every)
        if not self.items:
            raise MdhInputError(f"no images in {', '.join(str(p) for p in inputs)}")

    def _add(self, path, every):
        if not path.exists():
            raise MdhInputError(f"{path}: image, folder or video not found")
        ext = path.suffix.lower()
        if path.is_dir():
            files = sorted((p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS),
                           key=_natural_key)
            if not files:
                raise MdhInputError(f"{path}: no image files ({', '.join(IMAGE_EXTENSIONS)}) in the folder")
            for f in files:
                self.items.append((str(f), self._image_loader(f)))
        elif ext in IMAGE_EXTENSIONS:
            self.items.append((str(path), self._image_loader(path)))
        elif ext in VIDEO_EXTENSIONS + _RAW_VIDEO_EXTENSIONS:
            reader = open_video(path)
            self._readers.append(reader)
            for k in range(0, len(reader), every):
                self.items.append((f"{path}#{k}", lambda r=reader, k=k: r.read_gray(k)))
        else:
            raise MdhInputError(f"{path}: not an image ({', '.join(IMAGE_EXTENSIONS)}) or a video")

    @staticmethod
    def _image_loader(path):
        def load():
            img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise MdhInputError(f"{path}: cannot be decoded as an image")
            if img.ndim == 3:
                img = cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)
            return img
        return load

    def __len__(self):
        return len(self.items)

    def close(self):
        for r in self._readers:
            r.close()


def _short(name):
    """File name without folders for messages (keeps ``#frame``)."""
    return Path(name).name


def detect_all(source, pattern, max_blur_px, subpix_half_window_px, progress=None):
    """Detect the pattern in every image of an :class:`ImageSource`.

    Returns
    -------
    views : list of ViewDetection
    first_image : ndarray or None
        The first image with an accepted view (background of the coverage picture).

    Raises
    ------
    MdhInputError
        The pattern is in none of the images (the message names them and hints at a wrong
        ``--size``).
    """
    views, first = [], None
    items = source.items if progress is None else progress(source.items, total=len(source), desc="detect")
    for name, load in items:
        img = load()
        view = cp.detect_view(img, pattern, _short(name), max_blur_px=max_blur_px,
                              subpix_half_window_px=subpix_half_window_px)
        views.append(view)
        if first is None and view.accepted:
            first = img
    if all(v.uv_px is None for v in views):
        names = ", ".join(v.name for v in views[:5]) + (f" and {len(views) - 5} more" if len(views) > 5 else "")
        hint = cp.size_hint([(_short(n), load()) for n, load in source.items[:3]], pattern)
        raise MdhInputError(f"no {pattern.label} found in any of the {len(views)} images ({names}); "
                            f"check --pattern and --size{hint}")
    return views, first


# --- reports -------------------------------------------------------------------------------
def write_json(path, data):
    """Write ``data`` as indented JSON, atomically; an unwritable path is an input error."""
    try:
        with atomic_write(path) as fh:
            fh.write(json.dumps(data, indent=2) + "\n")
    except OSError as exc:
        raise MdhInputError(f"'{path}': cannot write file: {exc.strerror or exc}") from None


def write_png(path, image_bgr):
    """Write a BGR image as PNG, atomically."""
    with atomic_output_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image_bgr):
            raise MdhInputError(f"'{path}': cannot write the PNG")


def panel_report(cal, pattern):
    """JSON-ready dict of a :class:`PanelCalibration` (all views, errors, coverage)."""
    rms_by_name = dict(zip(cal.used, cal.view_rms_px.tolist()))
    views = []
    for v in cal.views:
        views.append({"image": v.name, "used": v.name in rms_by_name, "reason": v.reason,
                      "points": 0 if v.uv_px is None else int(len(v.uv_px)),
                      "edge_width_px": None if not np.isfinite(v.edge_width_px) else v.edge_width_px,
                      "rms_px": rms_by_name.get(v.name)})
    cam = cal.camera
    return {"camera": cam.id, "pattern": {"kind": pattern.kind, "size": [pattern.cols, pattern.rows],
                                          "square_mm": pattern.square_mm},
            "model": cal.model, "image_size": list(cam.image_size),
            "rms_px": cal.rms_px, "n_views": len(cal.views), "n_used": len(cal.used),
            "K": cam.K.tolist(), "dist": cam.dist.tolist(), "std": cal.intrinsics_std,
            "coverage": {k: v for k, v in cal.coverage.items()}, "views": views,
            "warnings": cal.warnings}


def calibrate_images(inputs, pattern, camera_id, every=1, max_blur_px=cp.BLUR_MAX_EDGE_WIDTH_PX,
                     subpix_half_window_px=None, model="standard", fix_k3=False, max_view_rms_px=None,
                     progress=None):
    """Calibrate one camera from panel images: detect the pattern in every image, then calibrate.

    Parameters
    ----------
    inputs : list of path-like
        Image files, folders or videos (as ``mdh calibrate panel`` takes them).
    pattern : mdh_core.calibrate.panel.Pattern
    camera_id : str
    every : int
        Video input: use every this many frames.
    max_blur_px, subpix_half_window_px, model, fix_k3, max_view_rms_px
        As :func:`mdh_core.calibrate.panel.detect_view` and :func:`~mdh_core.calibrate.panel.calibrate_views`.
    progress : callable, optional

    Returns
    -------
    cal : mdh_core.calibrate.panel.PanelCalibration
    first_image : ndarray or None
        The first image with an accepted view.
    """
    source = ImageSource(inputs, every=every)
    try:
        views, first = detect_all(source, pattern, max_blur_px, subpix_half_window_px, progress)
    finally:
        source.close()
    cal = cp.calibrate_views(views, pattern, camera_id=camera_id, model=model,
                             fix_k3=fix_k3, max_view_rms_px=max_view_rms_px)
    return cal, first


def write_panel_outputs(cal, first, pattern, json_path):
    """Write the camera JSON and its coverage picture ``<stem>.coverage.png``; returns the PNG's path."""
    json_path = Path(json_path)
    save_camera_json(cal.camera, json_path)
    used = [v for v in cal.views if v.name in set(cal.used)]
    png = cp.coverage_image([v.uv_px for v in used], cal.camera.image_size, cal.coverage, first,
                            title=f"{cal.camera.id}: {len(used)} views, RMS {cal.rms_px:.3f} px")
    png_path = json_path.with_name(json_path.stem + ".coverage.png")
    write_png(png_path, png)
    return png_path


def detect_wand_videos(videos, cameras, camera_files):
    """Detect the wand's two balls in every frame of one synchronised video per camera.

    Parameters
    ----------
    videos : list of path-like
    cameras : list of mdh_core.geometry.camera.Camera
        Their initial calibrations, in the same order.
    camera_files : list of path-like
        Where each camera was read from (for messages).

    Returns
    -------
    uv_px : list of ndarray
        Per camera, the balls' image positions per frame (see :func:`mdh_core.calibrate.wand.detect_wand_video`).
    reasons : dict frame -> str
        Why a frame has no detection (the first camera that failed names it).
    n_frames : int
    """
    uv, reasons, n_frames = [], {}, None
    for video, cam, cam_file in zip(videos, cameras, camera_files):
        reader = open_video(video)
        try:
            if tuple(reader.image_size) != tuple(cam.image_size):
                raise MdhInputError(
                    f"{video}: images are {reader.image_size[0]}x{reader.image_size[1]} px but "
                    f"{cam_file} is calibrated for {cam.image_size[0]}x{cam.image_size[1]} px")
            if n_frames is not None and len(reader) != n_frames:
                raise MdhInputError(f"{video}: {len(reader)} frames, but {videos[0]} has {n_frames}; "
                                    "the videos must be synchronised frame by frame")
            n_frames = len(reader)
            uv_k, reasons_k = cw.detect_wand_video(reader)
        finally:
            reader.close()
        uv.append(uv_k)
        for f, r in reasons_k.items():
            reasons.setdefault(f, f"{cam.id}: {r}")
    return uv, reasons, n_frames


def wand_report(cal, videos=()):
    """JSON-ready dict of a :class:`WandCalibration`."""
    lengths = cal.lengths_mm
    return {"cameras": [c.id for c in cal.cameras], "videos": [str(v) for v in videos],
            "reference_frame": f"{cal.cameras[0].id} (OpenCV camera frame)",
            "T_ref_from_cam": {c.id: T.tolist() for c, T in zip(cal.cameras, cal.T_ref_from_cam)},
            "wand_length_mm": cal.length_mm,
            "length_mean_mm": cal.length_mean_mm, "length_std_mm": cal.length_std_mm,
            "length_std_percent": 100.0 * cal.length_std_mm / cal.length_mm,
            "length_max_error_mm": float(np.max(np.abs(lengths - cal.length_mm))),
            "rms_px": dict(zip([c.id for c in cal.cameras], cal.rms_px.tolist())),
            "pairs": cal.pairs, "n_frames_used": int(len(cal.frames)),
            "frames": cal.frames.tolist(), "lengths_mm": lengths.tolist(),
            "rejected_frames": {str(f): r for f, r in cal.rejected.items()},
            "car_alignment": cal.car_alignment, "warnings": cal.warnings}
