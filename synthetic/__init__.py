"""Synthetic crash footage and analysis cases with exact ground truth (issues 5, 14, 20).

One world (:mod:`synthetic.world`: head, car parts, targets, motion, cameras, seeds) and one
case writer (:mod:`synthetic.casefile`), two renderers:

* the numpy fast path: :mod:`synthetic.fastcase` (``SynthSpec``, ``make_case``) with
  :mod:`synthetic.fastvideo` (numpy-rendered target videos);
* the Blender path: ``synth_command(scenario_path, out_dir, progress=None, ...) -> Path``, the
  ``mdh synth`` verb (:mod:`synthetic.scenario`, :mod:`synthetic.scene`, :mod:`synthetic.synth`,
  :mod:`synthetic.render`; RAW videos by :mod:`synthetic.rawcase`).

Nothing here needs bpy except :mod:`synthetic.render` (imported lazily to render). See
``docs/synthetic.md``.
"""

from synthetic.scenario import SCENARIO_DIR, Scenario, load_scenario, parse_scenario
from synthetic.synth import synth_command, write_case

__all__ = ["synth_command", "write_case", "load_scenario", "parse_scenario", "Scenario", "SCENARIO_DIR"]
