"""An in-memory video reader over a list of grey frames, for tracker tests.

Shared by ``tests/test_tracker.py``, ``tests/test_track_fast.py`` and ``tests/test_reacquire_gate.py``:
it offers what the tracker reads of a :class:`mdh_core.io.video.VideoReader` (``len``,
``image_size``, ``read_gray``, ``close``).
"""


class InMemoryFrames:
    """A reader over ``frames`` (list of (H, W) arrays); ``image_size`` is (W, H) px."""

    def __init__(self, frames):
        self.frames = frames
        self.image_size = (frames[0].shape[1], frames[0].shape[0])

    def __len__(self):
        return len(self.frames)

    def read_gray(self, i):
        return self.frames[i]

    def close(self):
        pass
