"""Where a plan is judged: the batched scorer ``score(scenes, plans)``, its flat core ``score_flat``, and
everything it is built from (docs/scoring.md, all sections).

- :mod:`~rtw_drive.scoring.geometry`: vectorised geometry (boxes, separating axes, rasters, polyline queries);
- :mod:`~rtw_drive.scoring.tracking`: the batched LQR + kinematic bicycle tracker;
- :mod:`~rtw_drive.scoring.pdm_closed`: PDM-Closed, the reference trajectory for EP;
- :mod:`~rtw_drive.scoring.route_lanes`: the on-route lanes DDC, TLC and PDM-Closed read (option ``route_lanes``);
- :mod:`~rtw_drive.scoring.metrics`: one sub-score per module, pure functions of arrays;
- :mod:`~rtw_drive.scoring.batch`: input checks, the gathered view of scene caches and the scene pool
  (:func:`clear_batches`);
- :mod:`~rtw_drive.scoring.kernels`: the numba backend switch for the compiled kernels (tracker, comfort, contacts,
  map tests, LK) and their numpy fallback;
- :mod:`~rtw_drive.scoring.contacts`: the ego-agent overlap search of NC, TTC and the open-loop collision test;
- :mod:`~rtw_drive.scoring.cache`: the per-scene caches (:func:`get_cache`, :func:`clear_cache`);
- :mod:`~rtw_drive.scoring.passes`: the sub-score passes over tracked states;
- :mod:`~rtw_drive.scoring.aggregation`: EP, PDMS, EPDMS and the result's keys;
- :mod:`~rtw_drive.scoring.api`: :func:`score`, :func:`score_flat`, :func:`score_human`, :func:`score_states`,
  :func:`track_plans`, :class:`Scorer`;
- :mod:`~rtw_drive.scoring.reference`: the slow per-plan reference scorer on shapely that checks this one.

Pipeline for N plans of any mix of scenes:

1. plans (ego frame) -> world frame -> 41 poses at 10 Hz -> LQR + kinematic bicycle (:mod:`rtw_drive.scoring.tracking`),
   all plans in one batch;
2. the map queries on the tracked states, for all plans of all scenes at once: footprint corners strictly inside
   a drivable polygon (DAC, "off road"), box centre in an intersection polygon and in an on-route lane (DDC),
   within 0.5 m of the route centreline (LK) -- one raster lookup per point
   (:class:`rtw_drive.scoring.geometry.MaskBank`), exact per-polygon shapely / segment tests only for points in
   mixed cells; footprint over a red on-route connector (TLC); progress along the route (EP); agent contacts
   (NC) and projected contacts (TTC) on an unpadded flat agent table, with a (plan, agent) bounding-box cull
   and a float32 centre-distance cull before the float64 separating-axis test; the "several lanes" and "rear
   axle in an intersection" flags only for the contacts that need them; C, C2 and HC from the tracked states;
3. EP against the scene's cached PDM-Closed reference, PDMS, EPDMS with the human filter (:mod:`rtw_drive.scoring.metrics`),
   open-loop L2 / collision and d_E on the raw plans.

``navsim_compat`` (default True) reproduces NAVSIM's released code and its quirks; False corrects them
(docs/scoring.md section 5.1). What depends on it is cached per value (:class:`~rtw_drive.scoring.cache.ScoringVariant`).
``route_lanes`` (default ``"roadblocks"``: the followed lanes, the same-direction lanes beside them and the
connectors joining them, NAVSIM's rule; ``"listed"``: ``scene.route_lane_ids`` only, as the conformance fixtures
handed scenes to NAVSIM) chooses the on-route lanes (docs/scoring.md section 3); each value has its own
:class:`~rtw_drive.scoring.cache.SceneCache`, which shares all but the on-route parts with the other.

Everything a scene needs that does not depend on the plan is built once and cached on the scene object
(``scene.__dict__["_rtw_cache"]``): the map masks, lane polygons, route line, agent arrays, the tracked
and scored PDM-Closed reference (:mod:`rtw_drive.scoring.pdm_closed`; EP's m_ref * progress_ref for PDMS and
EPDMS; :func:`reference_trajectory` shows it, ``references=`` of :func:`score` replaces it), and the human trajectory's
sub-scores for the human filter. The cache is rebuilt when the scene's parts are replaced (agents, lanes, lights,
ego, route or human trajectory, a list or one of its elements: :func:`get_cache` keeps the parts by reference,
:func:`~rtw_drive.scoring.cache.scene_fingerprint`) and is never pickled or deep-copied (the copy rebuilds its own);
after editing arrays in place call :func:`clear_cache`.

The rules are in docs/scoring.md and in the metric modules; the ones that live here:

- "ego centre" is the centre of the footprint box (1.461 m ahead of the rear axle); "the angle" to an agent
  is seen from the rear axle, computed as nuPlan does (:func:`rtw_drive.scoring.geometry.relative_angle`);
- map predicates test each polygon on its own, a point on a boundary being outside it (NAVSIM's per-polygon
  ``contains``): "several lanes at once" counts the lane and connector polygons
  (:func:`rtw_drive.scoring.geometry.lane_polygon`) holding a footprint corner; "in an intersection" is
  strictly inside an intersection-type drivable polygon (connectors do not count);
- NAVSIM v1.1 (PDMS: ``nc``, ``ttc``, ``ep``) keeps every agent; v2 (EPDMS: ``nc_epdms``, ``ttc_epdms``,
  ``ep_epdms``) drops the agents touching the ego at t = 0; ``epdms`` has the human filter on
  (``epdms_unfiltered`` off) and EC's weight 0 without an earlier plan;
- the human filter's input is the human plan (``scene.human_plan``) tracked and scored alone (EP = HC = 1);
- ``previous_plans`` (for EC) are the plans made 0.5 s earlier, in the ego frame of that time
  (``scene.ego.past_poses[10]``), tracked from the ego state then;
- with ``on_invalid="zero"`` a plan with NaN or inf gets 0 for every score, 1 for every collision rate,
  its distances computed on the plan with non-finite entries replaced by 0, and ``invalid`` = 1.
"""

from rtw_drive.scoring.aggregation import CONVENTIONS, EXTRA_KEYS, SCORE_KEYS
from rtw_drive.scoring.api import (
    Scorer,
    human_filter_input,
    pool_scenes,
    score,
    score_flat,
    score_human,
    score_states,
    track_plans,
)
from rtw_drive.scoring.batch import DT, ON_INVALID, clear_batches
from rtw_drive.scoring.cache import SceneCache, build_cache, clear_cache, get_cache, reference_trajectory
from rtw_drive.scoring.route_lanes import ROUTE_LANES, on_route_lane_ids

__all__ = [
    "CONVENTIONS",
    "DT",
    "EXTRA_KEYS",
    "ON_INVALID",
    "ROUTE_LANES",
    "SCORE_KEYS",
    "SceneCache",
    "Scorer",
    "build_cache",
    "clear_batches",
    "clear_cache",
    "get_cache",
    "human_filter_input",
    "on_route_lane_ids",
    "pool_scenes",
    "reference_trajectory",
    "score",
    "score_flat",
    "score_human",
    "score_states",
    "track_plans",
]
