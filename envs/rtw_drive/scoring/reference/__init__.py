"""The slow per-plan reference scorer, written directly on shapely (docs/scoring.md).

It implements the rules of docs/scoring.md a second time, for ONE trajectory at a time, with plain loops over
the 41 steps, a scalar LQR tracker and a scalar PDM-Closed, and shares nothing with the fast, vectorised scorer
(:func:`rtw_drive.score`) but the scene model and the vehicle dimensions. Its value is that independence: the
two must agree (``tests/test_scoring_agreement.py``), and this one is checked against the values NAVSIM's and
nuPlan's released code computed on the conformance fixtures (``tests/test_conformance_reference.py``). It is
slow on purpose (about a second per scene, most of it PDM-Closed's 2 x 15 proposals); use
:func:`rtw_drive.score` for anything else.

``navsim_compat=True`` (the default) reproduces NAVSIM's quirks (docs/scoring.md section 5.1); ``False`` gives
the corrected rules. ``route_lanes`` chooses the on-route lanes (section 3): ``"roadblocks"`` (the default) or
``"listed"`` (``scene.route_lane_ids`` only, as the conformance fixtures were made). Modules, by section of
docs/scoring.md:

- :mod:`~rtw_drive.scoring.reference.constants`: the constants, as read here;
- :mod:`~rtw_drive.scoring.reference.tracking`: section 2 (reference poses, profile fits with quirk 1, LQR,
  kinematic bicycle, initial state with quirk 3) and the ego's past states;
- :mod:`~rtw_drive.scoring.reference.map`: footprints (section 1) and the scene's polygons (section 3);
- :mod:`~rtw_drive.scoring.reference.observation`: what the ego can hit, the scene's future (section 3) or
  PDM-Closed's forecast (section 4);
- :mod:`~rtw_drive.scoring.reference.subscores`: the sub-scores of section 3 and the open-loop scores of
  sections 6 and 7;
- :mod:`~rtw_drive.scoring.reference.comfort`: C, C2, HC and EC (section 3);
- :mod:`~rtw_drive.scoring.reference.proposals`: PDM-Closed (section 4);
- :mod:`~rtw_drive.scoring.reference.aggregates`: EP, PDMS, EPDMS and the human filter (sections 3 and 5);
- :mod:`~rtw_drive.scoring.reference.api`: :func:`reference_score`, :func:`reference_score_batch`,
  :func:`reference_score_human`, :func:`reference_score_states`.
"""

from rtw_drive.scoring.reference.aggregates import ego_progress, epdms, human_filter, multiplier, pdms
from rtw_drive.scoring.reference.api import (
    reference_score,
    reference_score_batch,
    reference_score_human,
    reference_score_states,
)
from rtw_drive.scoring.reference.comfort import (
    comfort,
    comfort_flags_v1,
    comfort_flags_v2,
    comfort_signals,
    comfort_signals_v1,
    comfort_signals_v2,
    extended_comfort,
    history_comfort,
    history_states,
    is_comfortable,
)
from rtw_drive.scoring.reference.map import (
    SceneMap,
    agent_polygon,
    ego_center,
    ego_corners,
    ego_polygon,
    lane_polygon,
    on_route_lane_ids,
)
from rtw_drive.scoring.reference.observation import Observation, forecast_observation, truth_observation
from rtw_drive.scoring.reference.proposals import PDMClosedResult, pdm_closed, starting_lane
from rtw_drive.scoring.reference.subscores import open_loop, score_together, trajectory_subscores
from rtw_drive.scoring.reference.tracking import (
    initial_state,
    previous_plan_states,
    reference_poses,
    track,
    track_plan,
)

__all__ = [
    "Observation",
    "PDMClosedResult",
    "SceneMap",
    "agent_polygon",
    "comfort",
    "comfort_flags_v1",
    "comfort_flags_v2",
    "comfort_signals",
    "comfort_signals_v1",
    "comfort_signals_v2",
    "ego_center",
    "ego_corners",
    "ego_polygon",
    "ego_progress",
    "epdms",
    "extended_comfort",
    "forecast_observation",
    "history_comfort",
    "history_states",
    "human_filter",
    "initial_state",
    "is_comfortable",
    "lane_polygon",
    "multiplier",
    "on_route_lane_ids",
    "open_loop",
    "pdm_closed",
    "pdms",
    "previous_plan_states",
    "reference_poses",
    "reference_score",
    "reference_score_batch",
    "reference_score_human",
    "reference_score_states",
    "score_together",
    "starting_lane",
    "track",
    "track_plan",
    "trajectory_subscores",
    "truth_observation",
]
