"""The built wheel and sdist hold every module, and the installed wheel works without the source tree.

The full check of a user's install (a fresh virtual environment, the wheel's dependencies, ``sb3-rtw demo --quick``
and ``sb3-rtw recipes --quick --seeds 0`` run from it) is ``.ci/wheel_check``, a step of ``.ci/run``; this test is
the fast part of it that runs with the suite.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tarfile
import zipfile
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    tomllib = None

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
from packaging_checks import PACKAGE_ROOTS, source_modules  # noqa: E402


def _pyproject_version() -> str:
    text = (ROOT / "pyproject.toml").read_text()
    if tomllib is not None:
        return tomllib.loads(text)["project"]["version"]
    line = next(line for line in text.splitlines() if line.startswith("version = "))
    return line.split("=", 1)[1].strip().strip('"')


def _source_files() -> set[str]:
    """Every .py file of both packages, as the wheel names it (``rtw_drive/...`` for ``envs/rtw_drive/...``)."""
    files = set()
    for package, folder in PACKAGE_ROOTS.items():
        base = ROOT / folder
        for path in base.rglob("*.py"):
            if "__pycache__" not in path.parts:
                files.add(f"{package}/{path.relative_to(base).as_posix()}")
    return files


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--quiet", "-w", str(out), str(ROOT)],
        check=True,
        capture_output=True,
        text=True,
    )
    (path,) = out.glob("sb3_rtw-*.whl")
    return path


def test_wheel_holds_every_source_file(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
    missing = sorted(_source_files() - names)
    assert not missing, f"the wheel lacks {len(missing)} source files, e.g. {missing[:5]} (pyproject's package discovery)"
    assert {"sb3_rtw/py.typed", "rtw_drive/py.typed"} <= names


def test_wheel_metadata(wheel):
    version = _pyproject_version()
    assert wheel.name.startswith(f"sb3_rtw-{version}-")
    with zipfile.ZipFile(wheel) as z:
        dist_info = next(n.split("/")[0] for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        metadata = z.read(f"{dist_info}/METADATA").decode()
        entry_points = z.read(f"{dist_info}/entry_points.txt").decode()
    assert f"Version: {version}" in metadata
    assert "sb3-rtw = sb3_rtw.cli:main" in entry_points
    # never a CPU-only torch pin in the package's requirements
    torch_requirement = next(line for line in metadata.splitlines() if line.startswith("Requires-Dist: torch"))
    assert "+cpu" not in torch_requirement and "==" not in torch_requirement


def test_installed_wheel_imports_every_module_from_the_install(wheel, tmp_path):
    """``pip install --target`` the wheel, then import each module of the source tree from it, in a fresh process."""
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--quiet", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
    )
    env = {**os.environ, "PYTHONPATH": str(target), "MPLBACKEND": "Agg"}
    script = str(ROOT / "tests" / "packaging_checks.py")
    result = subprocess.run(
        [sys.executable, script, "--source", str(ROOT)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]
    n = len(source_modules(ROOT))
    assert f"imported {n} of {n} modules of sb3-rtw {_pyproject_version()}" in result.stdout


def test_version_has_one_source():
    import rtw_drive

    import sb3_rtw

    assert sb3_rtw.__version__ == rtw_drive.__version__ == _pyproject_version()
    for path in (ROOT / "sb3_rtw" / "__init__.py", ROOT / "envs" / "rtw_drive" / "__init__.py"):
        assert _pyproject_version() not in path.read_text(), f"{path.name} writes the version a second time"


def test_sdist_builds_a_complete_source_tree(tmp_path):
    pytest.importorskip("build")
    subprocess.run(
        [sys.executable, "-m", "build", "--sdist", "--no-isolation", "--outdir", str(tmp_path), str(ROOT)],
        check=True,
        capture_output=True,
    )
    (sdist,) = tmp_path.glob("sb3_rtw-*.tar.gz")
    with tarfile.open(sdist) as tar:
        names = {name.split("/", 1)[1] for name in tar.getnames() if "/" in name}
    expected = {
        f"{folder}/{f.split('/', 1)[1]}"
        for package, folder in PACKAGE_ROOTS.items()
        for f in _source_files()
        if f.startswith(package + "/")
    }
    missing = sorted(expected - names)
    assert not missing, f"the sdist lacks {missing[:5]}"
    for name in ("pyproject.toml", "LICENSE", "README.md", "CHANGELOG.md", "constraints.txt", "tests/data/scoring_golden.npz"):
        assert name in names, name
