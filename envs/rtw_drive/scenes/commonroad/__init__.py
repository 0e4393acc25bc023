"""CommonRoad scenarios as rtw_drive scenes (optional extra ``rtw_drive[commonroad]`` / ``sb3-rtw[commonroad]``).

Each CommonRoad XML file holds one map (a lanelet network) and recorded or simulated traffic. It is turned into
many NAVSIM-style queries: every recorded vehicle that has ``min_past`` seconds of past and 4 s of future at some
time ``t0`` can be the ego; its logged future is the human trajectory, every other obstacle replays its log
(non-reactive), the route is the lanelet sequence the logged path follows, and the command comes from the route's
turn.

Choices (documented in docs/commonroad.md):

- ``t0`` stride: 1.0 s by default (``stride=1.0``). Consecutive queries of one ego then overlap by 3 s of their
  4 s horizon: denser strides add near-duplicates rather than information, sparser ones waste short recordings.
- Ego geometry: the scorer's ego is the Pacifica of docs/scoring.md section 1 whatever the recorded vehicle's size;
  its rear axle is placed so that the Pacifica's box centre is the recorded box centre.
- Resampling: every track is linearly interpolated to 10 Hz on the query's clock (heading unwrapped first);
  files at dt = 0.2 s thus give exact states every other step. Outside its recorded interval an agent is
  ``valid = False``.
- The map is cropped to lanelets within ``crop_radius`` (default 200 m) of the ego at ``t0``: a 4 s plan cannot
  leave that disc inside the action box, and the scorer then works on tens rather than hundreds of lanelets.
- Map seams: boundaries of neighbouring lanelets closer than ``map_tolerance`` (default 5 cm) are snapped together
  and seams narrower than that closed (:mod:`~rtw_drive.scenes.commonroad.drivable`), so lane polygons tile the
  road and NAVSIM's per-polygon corner test holds on real maps; the road is not widened.
- Drivable areas: the closed union of the cropped lanelets, one "road" polygon per connected piece, and separately
  that of the lanelets inside intersections ("intersection"); both may be non-convex and have holes.
- Lane connectors: the lanelets an intersection's incomings lead into (CommonRoad's ``outgoing_*`` sets of an
  incoming, formerly ``successors_*``). A traffic light referenced by an incoming lanelet controls the connectors
  that lanelet leads into (or the lanelet itself where it leads into none); its cycle is sampled at 10 Hz.
- Speed limits come from ``MAX_SPEED`` traffic signs on the lanelet (m/s); None elsewhere.
- Headings (``heading="auto"``): where a file's recorded headings are off its vehicles' direction of travel by more
  than 0.25 degrees on median (a defect of the data, e.g. 0.73 degrees on the A9 file), the headings of the ego and
  of every obstacle are the direction of travel of the smoothed recorded positions while moving, the recorded ones
  when slow (:mod:`~rtw_drive.scenes.commonroad.headings`); files whose headings agree are loaded as recorded.
- Ego state at ``t0``: recorded speed; acceleration and yaw rate from least-squares lines through the recorded
  speed and heading over ``t0 +- 0.5 s`` (a one-step difference of noisy 10 Hz recordings is mostly noise).

Errors: a malformed file, a file whose recorded positions and velocities disagree under its declared time step
(``check_time_step``: median displacement / (dt * speed) over moving vehicles outside [0.8, 1.25]), or a file with
no usable vehicle raises :class:`CommonRoadImportError` naming the file and the reason; loading a folder skips such
files with one warning each.

Modules:

- :mod:`~rtw_drive.scenes.commonroad.reader`: reading a file, obstacle sizes and tracks, resampling to 10 Hz, the
  time-step check;
- :mod:`~rtw_drive.scenes.commonroad.headings`: recorded headings against the direction of travel, headings from the
  motion;
- :mod:`~rtw_drive.scenes.commonroad.drivable`: lane and drivable polygons without seams (snapping, closing);
- :mod:`~rtw_drive.scenes.commonroad.map`: the lanelet network as lanes and polygons;
- :mod:`~rtw_drive.scenes.commonroad.route`: the route the logged ego path follows, and its command;
- :mod:`~rtw_drive.scenes.commonroad.queries`: :func:`load_commonroad`, :func:`make_commonroad_env`.
"""

from rtw_drive.scenes.commonroad.queries import load_commonroad, make_commonroad_env
from rtw_drive.scenes.commonroad.reader import CommonRoadImportError

__all__ = ["CommonRoadImportError", "load_commonroad", "make_commonroad_env"]
