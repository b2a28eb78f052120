"""What scores a run against ground truth: the demo's session, its scores, its report and
the paper's fig. 3.

- :mod:`.setup` — the demo's capture scene (``assets/scenes/demo6.toml``) in its quick and
  full sizes;
- :mod:`.scoring` — calibration, markers and bones against the scene's truth, in the world
  of the L-frame (no alignment is fitted on the scored take);
- :mod:`.report` — ``summary.json`` and ``report.html``;
- :mod:`.fig3` — fig. 3 of the paper (centre error against radius and A/D bits), simulated.
"""

from .scoring import score_bones, score_calibration, score_markers
from .setup import demo_scene

__all__ = ["demo_scene", "score_calibration", "score_markers", "score_bones"]
