"""Slow, per-plan reference scorer written directly on shapely polygons (../shared/SCORING.md).

This package re-implements every section of SCORING.md for ONE plan at a time, with plain Python loops
over the 41 time steps, a scalar LQR tracker and scalar IDM proposals. It exists to check the fast,
vectorised scorer (:func:`rtw_drive.score`): the two must agree on random scenes and plans
(``tests/test_scoring_agreement.py``). It is slow on purpose (tens of milliseconds per plan, plus the
15 proposals per scene); use :func:`rtw_drive.score` for anything else.

Readings of SCORING.md where it leaves a detail open. Where NAVSIM fixes the detail, its choice is
taken, except where marked "(not NAVSIM)", with the reason. The fast scorer makes the same choices (its
metric modules document them) and the agreement test holds the two to them:

- Tracking (section 2): the plan is prefixed with the ego pose at t = 0 and linearly interpolated to
  41 poses (heading unwrapped); velocity and curvature profiles are fitted once over the 41 poses with
  the regularised least squares of nuPlan / NAVSIM; at step ``i`` the reference velocity is the profile
  at ``min(i + 10, 39)``, the curvature profile ``curvature[i:i+10]`` padded with its last value, and
  the lateral / heading errors are taken against reference pose ``i``. The initial state has the ego's
  speed, acceleration and yaw rate, and the steering angle the kinematic bicycle needs for that yaw rate
  (``atan(wheelbase * yaw_rate / speed)``, 0 at or below 0.2 m/s) (not NAVSIM: its logs carry no
  steering angle and it starts from 0; our scenes carry the yaw rate, which fixes it).
- Footprints: the ego box from its rear axle (front 4.049 m, rear 1.127 m, width 2.297 m). "Ego centre"
  (EP, DDC, LK) is the box centre, 1.461 m ahead of the rear axle, as NAVSIM uses. Relative angles
  ("ahead" < 30 degrees, "behind" > 150 degrees) are those of the agent's box centre seen from the ego
  rear axle, against the ego heading (nuPlan's ``is_agent_ahead`` / ``is_agent_behind``).
- Map polygons: a lane is its ``left_boundary`` + ``right_boundary`` when given, else its centreline
  offset by half its width to each side with mitred vertices (offset scale at most 2) and flat ends. A
  point is "in" the drivable area / an intersection when strictly inside (a point on the boundary is
  outside); "in an intersection" means the ego centre is inside an intersection-type drivable polygon or
  a lane-connector polygon (one definition for DDC, LK and TTC; NAVSIM's TTC uses the rear axle and the
  intersection layer only, with a TODO to fix it).
- In several lanes (NC, TTC), NAVSIM's rule: more than one lane / connector polygon holds a footprint
  corner and none holds all four.
- NC is the minimum over the contacts; as NAVSIM, an agent is ignored for the rest of the plan after its
  first not-at-fault contact (agents are non-reactive: a car that rear-ends the ego drives on through it,
  and the later frontal phase of the same crash is not the ego's fault); likewise for TTC after a harmless
  projected hit (steps in time order, then the projections 0.3, 0.6, 0.9 s). Agents already in contact
  with the ego at t = 0 are ignored for the whole plan (NC, TTC, open loop).
- DDC: a lane "runs in the route's direction" piecewise: each centreline segment's piece of the lane
  polygon counts when the segment heading is within 90 degrees of the route heading at the projection
  of the segment midpoint (a lane given by boundaries counts whole when all its segments do). A
  displacement counts when the step it ends in is outside; the window is 1 s = 10 displacements (not
  NAVSIM, which sums 11 because it includes both ends).
- TTC: the ego box at step ``t`` is shifted by ``speed * dt`` along its heading for ``dt`` = 0.3, 0.6,
  0.9 s and intersected with the agents at step ``t + 3, 6, 9`` (skipped beyond step 40); only steps
  with speed >= 5e-3 m/s. "PDMS looks 4 s ahead": ``ttc`` uses every step t = 0..40; "EPDMS uses a 1 s
  future window": ``ttc_epdms`` only the hits at steps t <= 10.
- EP: the plan's raw progress over ``max(best safe proposal progress, own progress)``; ``ep`` uses the
  PDMS safety filter (NC > 0 and DAC > 0) and multiplier NC * DAC, ``ep_epdms`` the EPDMS filter and
  multiplier NC * DAC * DDC * TLC (the EPDMS aggregate uses ``ep_epdms`` and ``ttc_epdms``).
- Proposals (section 4): the route centreline (deduplicated, extended 1 km straight at both ends) and its
  +-1 m mitred offsets; speed limit of the route lane nearest the ego rear axle. The IDM starts at the
  projection of the rear axle with the ego's speed; Euler steps (position with the old speed, speed
  clipped at 0); obstacles at each step are the valid agents whose centre projects ahead of the ego's
  front bumper and whose box comes within half the ego width of the path (the gap is to the box's rear
  extent along the path, the leader speed its speed along the path, >= 0) and the first centreline point
  of each red on-route connector (located on the route and carried over to the offset paths vertex by
  vertex); the nearest leads; gaps below 0.1 m count as 0.1 m. The 41 path poses
  (heading from a 1 m chord) are tracked from the ego pose and scored like plans.
- Comfort: longitudinal acceleration is the tracked acceleration state, lateral acceleration ``speed *
  yaw rate`` (NAVSIM reads a lateral acceleration state its bicycle keeps at 0); both smoothed
  (window 8, order 2); jerk is the derivative (window 15, order 2) of the smoothed acceleration
  magnitude, longitudinal jerk that of the smoothed longitudinal acceleration; yaw rate and yaw
  acceleration are derivatives of the unwrapped heading (window 5, orders 2 and 3); values rounded to 8
  decimals as NAVSIM does; windows are cut to the signal length.
- HC: the 15 past states (t = -1.5 ... -0.1 s) from forward differences of the past poses: speed is the
  displacement projected on the heading per 0.1 s, acceleration the speed difference (ending at the
  ego's current speed), yaw rate the heading difference.
- EC: the previous plan (ego frame at t = -0.5 s, ``past_poses[10]``) is tracked from that past state;
  the filtered longitudinal acceleration, jerk, yaw rate and yaw acceleration of this plan at t = 0 ...
  3.5 s are compared with the previous plan's at the same times (RMS <= bound passes).
- Human (section 5): the 41 human states are scored as given (not tracked), acceleration and yaw rate
  from ``np.gradient`` of speed and unwrapped heading, EC = 1; the human filter uses its EPDMS
  sub-scores (``ep_epdms``, ``ttc_epdms`` for EP and TTC).
- Open loop (section 6): ``l2_*`` / ``collision_*`` are the "uniad" convention, also under ``*_uniad``;
  ``*_stp3`` the "stp3" one. A waypoint at which the human footprint overlaps an agent is left out:
  ``collision_{t}s_valid`` is 0 and the uniad value 0; stp3 averages over the valid waypoints up to t
  (0 and not valid if none).

Modules:

- :mod:`~rtw_drive.scoring.reference.constants`: SCORING.md's constants as read here;
- :mod:`~rtw_drive.scoring.reference.map`: footprints, lane polygons and one scene's map polygons;
- :mod:`~rtw_drive.scoring.reference.tracking`: the scalar tracker (section 2), human and past states;
- :mod:`~rtw_drive.scoring.reference.comfort`: C, HC and EC;
- :mod:`~rtw_drive.scoring.reference.subscores`: the section 3 sub-scores and the open-loop scores;
- :mod:`~rtw_drive.scoring.reference.proposals`: the IDM proposals (section 4) and EP's best progress;
- :mod:`~rtw_drive.scoring.reference.aggregates`: PDMS, EPDMS and the human filter (section 5);
- :mod:`~rtw_drive.scoring.reference.api`: :func:`reference_score`, :func:`reference_score_batch`,
  :func:`reference_score_states`.
"""

from rtw_drive.scoring.reference.aggregates import epdms_from, epdms_subscores, human_filter, pdms
from rtw_drive.scoring.reference.api import reference_score, reference_score_batch, reference_score_states
from rtw_drive.scoring.reference.comfort import (
    comfort_signals,
    extended_comfort,
    history_comfort,
    is_comfortable,
    state_comfort_signals,
)
from rtw_drive.scoring.reference.map import agent_polygon, ego_center, ego_corners, ego_polygon, lane_polygon
from rtw_drive.scoring.reference.proposals import best_proposal_progress, reference_proposals
from rtw_drive.scoring.reference.subscores import open_loop, score_states
from rtw_drive.scoring.reference.tracking import human_states_full, interpolate_plan, past_states, track_plan, track_poses

__all__ = [
    "agent_polygon",
    "best_proposal_progress",
    "comfort_signals",
    "ego_center",
    "ego_corners",
    "ego_polygon",
    "epdms_from",
    "epdms_subscores",
    "extended_comfort",
    "history_comfort",
    "human_filter",
    "human_states_full",
    "interpolate_plan",
    "is_comfortable",
    "lane_polygon",
    "open_loop",
    "past_states",
    "pdms",
    "reference_proposals",
    "reference_score",
    "reference_score_batch",
    "reference_score_states",
    "score_states",
    "state_comfort_signals",
    "track_plan",
    "track_poses",
]
