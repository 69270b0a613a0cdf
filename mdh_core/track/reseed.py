"""Several seeds per target and camera (CONTRACT.md "Seeds and hints"): a later seed row
re-seeds the target from that frame on.

The seeds of one camera are grouped into generations: generation 0 holds each target's first
seed (lowest frame), generation 1 its second, ... Each generation is seeded like a seeds file
of one row per target (:func:`mdh_core.track.seeding.seed_targets`: the target's model is
measured afresh in the re-seed frame, as the target may look different by then). The
measurement loop (:func:`mdh_core.track.loop.track_seeded`) ends the target's earlier track
at the frame of its next seed and starts again from the new one: rows before the re-seed
frame come from the earlier seed, exactly as without the re-seed.

A re-seed that cannot be measured is skipped with a warning (``on_seed_failure = "skip"``),
and the target keeps being tracked from its earlier seed.
"""

from __future__ import annotations

from mdh_core.track.seeding import seed_targets


def camera_seed_generations(seeds, cam_id):
    """The seeds of camera ``cam_id`` in generations.

    Parameters
    ----------
    seeds : mdh_core.io.tables.Tracks
        The seeds file's rows (no two for the same frame, camera and target: ``read_tracks``).
    cam_id : str

    Returns
    -------
    list of dict target -> (frame0, (u, v) px)
        Generation ``g`` holds the ``g``-th seed (by frame) of every target with more than
        ``g`` seeds in that camera; empty when the camera has no seeds.
    """
    m = seeds.camera == cam_id
    per_target = {}
    for f, t, uv in zip(seeds.frame[m], seeds.target[m], seeds.uv_px[m]):
        per_target.setdefault(str(t), []).append((int(f), (float(uv[0]), float(uv[1]))))
    generations = []
    for t, rows in per_target.items():
        for g, row in enumerate(sorted(rows, key=lambda r: r[0])):
            if g == len(generations):
                generations.append({})
            generations[g][t] = row
    return generations


def seed_generations(reader, generations, algorithm, options=None, where="", owners=None):
    """Seed every generation of a camera's seeds: list of SeededTarget, by seed frame.

    Parameters
    ----------
    reader : VideoReader
    generations : list of dict target -> (frame0, (u, v) px)
        From :func:`camera_seed_generations`.
    algorithm, options, where, owners
        As :func:`mdh_core.track.seeding.seed_targets`.

    Returns
    -------
    list of SeededTarget
        A target may appear several times, at different ``frame0``.
    """
    out = []
    for gen in generations:
        out.extend(seed_targets(reader, gen, algorithm, options, where, owners))
    return sorted(out, key=lambda s: s.frame0)
