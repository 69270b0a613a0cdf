"""Frames decoded ahead of their use, in a background thread (the tracker, the overlay video)."""

from __future__ import annotations

import queue
import threading

#: Frames decoded ahead of the measurement by the reader thread.
PREFETCH_FRAMES = 8


def prefetch_map(fn, items, depth=PREFETCH_FRAMES, name="mdh-prefetch"):
    """Yield ``(item, fn(item))`` for ``items`` in order, ``fn`` run in a background thread.

    Decoding and scaling (OpenCV, numpy, ``os.pread``) release the GIL, so they run on another
    core while the consumer works. At most ``depth`` results wait (memory bounded by the items in
    flight, not by their number); an error of ``fn`` is raised in the consumer, and leaving the
    loop early stops the thread.

    Parameters
    ----------
    fn : callable(item) -> object
    items : iterable
        Consumed by the background thread, in order.
    depth : int
        Results computed ahead, at most.
    name : str
        The thread's name.

    Yields
    ------
    (item, object)
    """
    q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
    stop = threading.Event()
    done = object()

    def work():
        try:
            for i in items:
                if stop.is_set():
                    return
                q.put((i, fn(i)))
            q.put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put((done, exc))

    th = threading.Thread(target=work, name=name, daemon=True)
    th.start()
    try:
        while True:
            i, value = q.get()
            if i is done:
                if value is not None:
                    raise value
                return
            yield i, value
    finally:
        stop.set()
        while th.is_alive():          # unblock a full queue so the thread can end
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.05)


def prefetch_frames(reader, frames):
    """Yield ``(frame, grey image)`` for ``frames``, decoded in a background thread.

    Decoding (OpenCV, numpy I/O) releases the GIL, so it overlaps the measurements. At most
    :data:`PREFETCH_FRAMES` frames wait decoded; a reader error is raised in the consumer.

    Parameters
    ----------
    reader : VideoReader
        ``read_gray(i)`` returns frame ``i`` as a grey image, shape (h, w).
    frames : iterable of int
        The frames to read, in order.

    Yields
    ------
    (int, ndarray)
        The frame number and its grey image, shape (h, w).
    """
    return prefetch_map(reader.read_gray, frames, PREFETCH_FRAMES, name="mdh-frame-reader")


def prefetch_track_frames(reader, frames):
    """As :func:`prefetch_frames`, but 12-bit packed RAW frames come as
    :class:`mdh_core.io.regions.LazyFrame`: read in the background thread, unpacked where the
    tracker looks (:func:`mdh_core.io.regions.region_reader`; other videos: whole grey images);
    the background thread decodes each frame around the tracker's last windows ahead of its use
    (:class:`mdh_core.io.regions.RegionHints`).

    Parameters
    ----------
    reader : VideoReader
    frames : iterable of int

    Yields
    ------
    (int, ndarray or LazyFrame)
        The frame number and its grey image, shape (h, w).
    """
    from mdh_core.io.regions import RegionHints, region_reader

    read = region_reader(reader, RegionHints())
    if read is None:
        return prefetch_frames(reader, frames)
    return prefetch_map(read, frames, PREFETCH_FRAMES, name="mdh-frame-reader")
