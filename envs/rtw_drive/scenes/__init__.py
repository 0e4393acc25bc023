"""Where a scene is made: the :class:`Scene` data model and everything that builds scenes.

- :mod:`~rtw_drive.scenes.scene`: :class:`Scene` and its parts (plain data, ``to_dict`` / ``from_dict``);
- :mod:`~rtw_drive.scenes.vehicle`: the ego vehicle's dimensions;
- :mod:`~rtw_drive.scenes.roads`: road, intersection and merge geometry for the generator;
- :mod:`~rtw_drive.scenes.driver`: the rule-based human driver of generated scenes;
- :mod:`~rtw_drive.scenes.generator`: ``make_scenes(suite, seeds)``, ``SUITES``, ``suite_seeds(suite)``;
- :mod:`~rtw_drive.scenes.commonroad`: CommonRoad files as scenes (optional extra ``commonroad``).

Only the data model is imported here; the generator and the importer are loaded when first used.
"""

from rtw_drive.scenes.scene import Agent, DrivableArea, EgoState, Lane, Scene, SceneValidationError, TrafficLight

__all__ = ["Agent", "DrivableArea", "EgoState", "Lane", "Scene", "SceneValidationError", "TrafficLight"]
