"""The former name of :mod:`sb3_rtw.experiments.recipe_table` (the ``sb3-rtw recipes`` command), kept as an alias.

The recipe-table command shared its name with :mod:`sb3_rtw.recipes` (the stage recipes a user calls); it now lives
in :mod:`sb3_rtw.experiments.recipe_table`. ``import sb3_rtw.experiments.recipes`` and its sub-modules
(``.config``, ``.trials``, ``.report``) still work and are the same module objects.
"""

from __future__ import annotations

import sys

from sb3_rtw.experiments import recipe_table as _table
from sb3_rtw.experiments.recipe_table import *  # noqa: F403
from sb3_rtw.experiments.recipe_table import __all__, config, report, sweep, trials  # noqa: F401

for _name in ("config", "trials", "report", "sweep"):
    sys.modules[f"{__name__}.{_name}"] = getattr(_table, _name)
del _name
