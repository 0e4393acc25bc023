"""Checks of an installed sb3-rtw: every module of the source tree is installed, imports, and comes from the install.

Used by ``tests/test_packaging.py`` (a wheel installed with ``pip install --target``) and run as a script by
``.ci/wheel_check`` inside a fresh virtual environment that holds the wheel and nothing of the clone::

    python tests/packaging_checks.py --source /path/to/clone
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

#: source folder of each top-level package, relative to the repository root
PACKAGE_ROOTS = {"sb3_rtw": "sb3_rtw", "rtw_drive": "envs/rtw_drive"}


def source_modules(root: str | os.PathLike) -> list[str]:
    """Every importable module of both packages in the source tree at ``root`` (packages and plain modules)."""
    names = []
    for package, folder in PACKAGE_ROOTS.items():
        base = Path(root) / folder
        for path in sorted(base.rglob("*.py")):
            if "__pycache__" in path.parts:
                continue
            relative = path.relative_to(base).with_suffix("")
            parts = [package, *relative.parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            elif parts[-1] == "__main__":
                continue
            # only folders that are packages (an __init__.py all the way down) are importable
            if all((base.joinpath(*relative.parts[:i]) / "__init__.py").exists() for i in range(len(relative.parts))):
                names.append(".".join(parts))
    return sorted(set(names))


def import_all(modules: list[str], forbidden_root: str | os.PathLike | None = None) -> dict[str, str]:
    """Import every module; return ``{module: problem}`` for those that fail or load from ``forbidden_root``."""
    problems = {}
    forbidden = str(Path(forbidden_root).resolve()) + os.sep if forbidden_root is not None else None
    for name in modules:
        try:
            module = importlib.import_module(name)
        except Exception as exc:  # every failure is reported by name
            problems[name] = f"{type(exc).__name__}: {exc}"
            continue
        origin = getattr(module, "__file__", None)
        if origin is None:
            problems[name] = "no __file__ (a namespace package: its __init__.py was not installed)"
        elif forbidden is not None and str(Path(origin).resolve()).startswith(forbidden):
            problems[name] = f"imported from the source tree ({origin}), not from the install"
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", required=True, help="the repository root whose modules must all be installed")
    args = parser.parse_args(argv)
    modules = source_modules(args.source)
    problems = import_all(modules, forbidden_root=args.source)
    for name, problem in problems.items():
        print(f"{name}: {problem}", file=sys.stderr)
    import sb3_rtw

    print(f"imported {len(modules) - len(problems)} of {len(modules)} modules of sb3-rtw {sb3_rtw.__version__}")
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
