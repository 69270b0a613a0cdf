"""Target models, subpixel detectors and the drift-free tracker.

How a target is tracked: it is seeded from a click in the frame where its tracking starts
(:mod:`~mdh_core.track.seeding`: shape and a model fixed for the whole track, so errors do not
accumulate), predicted each frame from its own motion or its neighbours'
(:mod:`~mdh_core.track.predict`), measured afresh against its model, lost and re-acquired
(:mod:`~mdh_core.track.loop`), in worker processes for large jobs
(:mod:`~mdh_core.track.workers`). :func:`mdh_core.track.stage.track_case` runs it for a
whole case; :mod:`~mdh_core.track.options` lists the case's ``[tracking]`` options. Targets
are rendered by :mod:`~mdh_core.track.targets` and measured by :mod:`~mdh_core.track.detectors`.
"""
