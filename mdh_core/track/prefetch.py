"""Frames decoded ahead of the measurements, in a background thread."""

from __future__ import annotations

import queue
import threading

#: Frames decoded ahead of the measurement by the reader thread.
PREFETCH_FRAMES = 8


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
    q: queue.Queue = queue.Queue(maxsize=PREFETCH_FRAMES)
    stop = threading.Event()
    done = object()

    def work():
        try:
            for i in frames:
                if stop.is_set():
                    return
                q.put((i, reader.read_gray(i)))
            q.put((done, None))
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            q.put((done, exc))

    th = threading.Thread(target=work, name="mdh-frame-reader", daemon=True)
    th.start()
    try:
        while True:
            i, img = q.get()
            if i is done:
                if img is not None:
                    raise img
                return
            yield i, img
    finally:
        stop.set()
        while th.is_alive():          # unblock a full queue so the thread can end
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.05)
