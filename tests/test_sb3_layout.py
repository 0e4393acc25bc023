"""The layout of sb3_rtw: the library never imports rtw_drive, the public names and old import paths still resolve."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import os
import pkgutil
import subprocess
import sys

import pytest

import sb3_rtw

PACKAGE = os.path.dirname(sb3_rtw.__file__)
#: the parts of sb3_rtw that run the library on rtw_drive (the only ones allowed to import it)
EXPERIMENT_MODULES = ("sb3_rtw.experiments", "sb3_rtw.cli", "sb3_rtw.__main__")


def _library_modules() -> list[str]:
    names = ["sb3_rtw"]
    for info in pkgutil.walk_packages([PACKAGE], prefix="sb3_rtw."):
        if not any(info.name == m or info.name.startswith(f"{m}.") for m in EXPERIMENT_MODULES):
            names.append(info.name)
    return sorted(names)


def _imported_modules(path: str) -> set[str]:
    with open(path) as f:
        tree = ast.parse(f.read(), filename=path)
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_library_modules_are_found():
    modules = _library_modules()
    for name in ("sb3_rtw.grpo", "sb3_rtw.schedule", "sb3_rtw.stages", "sb3_rtw.tb", "sb3_rtw.policies.gaussian"):
        assert name in modules
    assert not any(name.startswith("sb3_rtw.experiments") for name in modules)


@pytest.mark.parametrize("module", _library_modules())
def test_library_module_does_not_import_rtw_drive(module):
    spec = importlib.util.find_spec(module)
    imported = _imported_modules(spec.origin)
    assert not {name for name in imported if name == "rtw_drive" or name.startswith("rtw_drive.")}, (
        f"{module} imports rtw_drive; driving-specific code belongs in sb3_rtw.experiments"
    )


def test_importing_the_library_loads_no_rtw_drive():
    code = (
        "import importlib, sys\n"
        f"for name in {_library_modules()!r}:\n"
        "    importlib.import_module(name)\n"
        "loaded = sorted(m for m in sys.modules if m == 'rtw_drive' or m.startswith('rtw_drive.'))\n"
        "assert not loaded, loaded\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]


def test_public_names_resolve():
    for name in sb3_rtw.__all__:
        assert getattr(sb3_rtw, name) is not None, name


def test_schedule_reexports_the_stage_definitions():
    from sb3_rtw import schedule, stages

    # saved models pickle sb3_rtw.schedule.StageLRSchedule (see test_legacy_models.py)
    for name in stages.__all__:
        assert getattr(schedule, name) is getattr(stages, name), name
    assert sb3_rtw.Stage is stages.Stage and sb3_rtw.Plateau is stages.Plateau


@pytest.mark.parametrize("old", ["sb3_rtw.demo", "sb3_rtw.plotting"])
def test_moved_modules_leave_no_shim(old):
    assert importlib.util.find_spec(old) is None, f"{old} moved to sb3_rtw.experiments"
