"""Deterministic scene generator: ``make_scenes(suite, seeds) -> list[Scene]``.

Each (suite, seed) pair seeds its own ``numpy.random.Generator`` (PCG64) through a
``SeedSequence`` built from a CRC32 of the suite name and the seed: no global random state, no
``hash()``, no set or dict-order dependence, so the same pair gives the same scene on any machine
(stored floats are rounded to 1e-6 so that last-bit differences of transcendental functions between
platforms do not show).

Scene types and their shares are in :data:`SCENE_SHARES`; every size and distribution is written down
with its rationale in docs/scenes.md. Agents move non-reactively (they never react to the planned ego)
with the Intelligent Driver Model along their lanes, stop at red lights and walk at 1.0-1.6 m/s; the
human trajectory comes from :func:`rtw_drive.scenes.driver.drive` with a per-scene :class:`DriverStyle`.

Modules:

- :mod:`~rtw_drive.scenes.generator.suites`: suites, seeds, scene-type shares, each scene's random stream;
- :mod:`~rtw_drive.scenes.generator.traffic`: background vehicles (IDM), pedestrians, static objects;
- :mod:`~rtw_drive.scenes.generator.context`: what a scene accumulates before assembly, shared builder helpers;
- one module per scene family: :mod:`~rtw_drive.scenes.generator.road`,
  :mod:`~rtw_drive.scenes.generator.intersection`, :mod:`~rtw_drive.scenes.generator.crosswalk`,
  :mod:`~rtw_drive.scenes.generator.static_obstacle`, :mod:`~rtw_drive.scenes.generator.merge`;
- :mod:`~rtw_drive.scenes.generator.assembly`: overlap culls, the human drive, the global transform;
- :mod:`~rtw_drive.scenes.generator.make`: :func:`make_scene`, :func:`make_scenes`.
"""

from rtw_drive.scenes.generator.make import make_scene, make_scenes
from rtw_drive.scenes.generator.suites import SCENE_SHARES, SCENE_TYPES, SUITES, suite_seeds

__all__ = ["SCENE_SHARES", "SCENE_TYPES", "SUITES", "make_scene", "make_scenes", "suite_seeds"]
