"""Where a plan is judged: the batched scorer ``score(scenes, plans)``, its flat core ``score_flat``, and
everything it is built from (SCORING.md, all sections).

- :mod:`~rtw_drive.scoring.geometry`: vectorised geometry (boxes, separating axes, rasters, polyline queries);
- :mod:`~rtw_drive.scoring.tracking`: the batched LQR + kinematic bicycle tracker;
- :mod:`~rtw_drive.scoring.proposals`: the PDM-Closed reference proposals for EP;
- :mod:`~rtw_drive.scoring.metrics`: one sub-score per module, pure functions of arrays;
- :mod:`~rtw_drive.scoring.batch`: input checks and the per-call batch of scene caches;
- :mod:`~rtw_drive.scoring.cache`: the per-scene caches (:func:`get_cache`, :func:`clear_cache`);
- :mod:`~rtw_drive.scoring.passes`: the sub-score passes over tracked states;
- :mod:`~rtw_drive.scoring.aggregation`: EP, PDMS, EPDMS and the result's keys;
- :mod:`~rtw_drive.scoring.api`: :func:`score`, :func:`score_flat`, :func:`score_human`, :func:`score_states`,
  :class:`Scorer`;
- :mod:`~rtw_drive.scoring.reference`: the slow per-plan reference scorer on shapely that checks this one.

Pipeline for N plans of any mix of scenes:

1. plans (ego frame) -> world frame -> 41 poses at 10 Hz -> LQR + kinematic bicycle (:mod:`rtw_drive.scoring.tracking`),
   all plans in one batch;
2. the map queries on the tracked states, for all plans of all scenes at once: footprint corners in the
   drivable union (DAC, "off road"), box centre in an intersection, in a same-direction lane (DDC), within
   0.5 m of a centreline (LK) -- one raster lookup per point (:class:`rtw_drive.scoring.geometry.MaskBank`), exact
   shapely / segment tests only for points in mixed cells; footprint over a red on-route connector (TLC);
   progress along the route (EP); agent contacts (NC) and projected contacts (TTC) on an unpadded flat
   agent table, with a (plan, agent) bounding-box cull and a float32 centre-distance cull before the
   float64 separating-axis test; the "several lanes" flag only for the contacts that need it;
3. the sub-scores (:mod:`rtw_drive.scoring.metrics`), EP against the scene's cached reference proposals, PDMS,
   EPDMS with the human filter, open-loop L2 / collision and d_E on the raw plans.

Everything a scene needs that does not depend on the plan is built once and cached on the scene object
(``scene.__dict__["_rtw_cache"]``): the map masks, lane polygons, route line, agent arrays, the tracked
and scored reference proposals (best safe progress for PDMS and EPDMS), and the human trajectory's
scores (the human filter and the human's own row, :func:`score_human`). The cache is rebuilt when the
scene's parts are replaced (agents, lanes, lights, ego, route or human trajectory: :func:`get_cache` keeps a
cheap fingerprint) and is never pickled or deep-copied (the copy rebuilds its own); after editing arrays in
place call :func:`clear_cache`.

Interpretations of SCORING.md are documented in the metric modules; the ones that live here:

- "ego centre" is the centre of the footprint box (1.461 m ahead of the rear axle); "relative angle"
  for ahead/behind is seen from the rear axle, as nuPlan does;
- "several lanes at once" (NAVSIM's rule): more than one lane polygon
  (:func:`rtw_drive.scoring.geometry.lane_polygon`, connectors included) holds a footprint corner and none holds all four;
- "in an intersection": the box centre is in an intersection-type drivable area or a lane-connector polygon;
- as NAVSIM does, an agent is ignored for the rest of a plan after its first not-at-fault contact (NC) or
  its first harmless projected contact (TTC), so that a non-reactive car that rear-ends the ego and
  drives on through it is not blamed on the ego (:func:`rtw_drive.scoring.metrics.collision.before_first_clear`);
- map queries are exact: rasters (:class:`rtw_drive.scoring.geometry.GridMask`, ``SegmentIndex``) only decide which
  points need the exact shapely test; agent culls use float32 with a 5 cm margin, contacts are then
  decided by the float64 separating-axis test;
- keys ``ep`` and ``ttc`` are the PDMS variants; ``ep_epdms`` and ``ttc_epdms`` the EPDMS ones;
  ``epdms`` has the human filter on (``epdms_unfiltered`` off);
- the human trajectory (``scene.human_states``, already 10 Hz) is scored directly as 41 states, with its
  acceleration and yaw rate from finite differences; its EC is 1 (no earlier plan);
- ``previous_plans`` (for EC) are the plans made 0.5 s earlier, in the ego frame of that time
  (``scene.ego.past_poses[10]``), tracked from the ego state then (speed, acceleration and yaw rate from
  the past poses);
- with ``on_invalid="zero"`` a plan with NaN or inf gets 0 for every score, 1 for every collision rate,
  its distances computed on the plan with non-finite entries replaced by 0, and ``invalid`` = 1.
"""

from rtw_drive.scoring.aggregation import CONVENTIONS, EXTRA_KEYS, SCORE_KEYS
from rtw_drive.scoring.api import Scorer, score, score_flat, score_human, score_states
from rtw_drive.scoring.batch import DT, ON_INVALID
from rtw_drive.scoring.cache import SceneCache, build_cache, clear_cache, get_cache

__all__ = [
    "CONVENTIONS",
    "DT",
    "EXTRA_KEYS",
    "ON_INVALID",
    "SCORE_KEYS",
    "SceneCache",
    "Scorer",
    "build_cache",
    "clear_cache",
    "get_cache",
    "score",
    "score_flat",
    "score_human",
    "score_states",
]
