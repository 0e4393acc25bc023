"""Scene generation speed (issue 2, "Performance": at least 500 scenes/s on one core).

Times ``rtw_drive.make_scenes`` over a suite's seed list on one core (the process pins itself to one CPU
and one BLAS thread before importing numpy) and prints scenes per wall-clock second and per CPU second
of this process. On a shared machine the wall-clock figure includes time spent waiting for the core, the
CPU figure does not (the load average is printed with them); both are the best of ``--repeats`` runs
(the run least disturbed by other jobs), the median is printed too.

``--compare REV`` also times the generator of a git revision (its generator, ``driver.py`` and ``roads.py``,
read with ``git show`` into a temporary package; scene.py and vehicle.py are today's),
interleaved with the current one in chunks of 128 scenes so that both see the same machine load, and
prints the ratio. It checks that both give the same scenes (``to_dict()`` of the first 64 seeds).

Usage::

    python benchmarks/bench_generation.py                      # navtest, 1,024 scenes, 3 runs
    python benchmarks/bench_generation.py --suite train --repeats 1
    python benchmarks/bench_generation.py --compare HEAD       # before / after, in one run
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import argparse  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import re  # noqa: E402
import shlex  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from rtw_drive.scenes.generator import SUITES, make_scenes, suite_seeds  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TARGET = 500.0  #: scenes/s on one core (issue 2)
CHUNK = 128


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(REPO), *args], check=True, capture_output=True, text=True).stdout


def _load_revision(rev: str, tmp: Path):
    """``make_scenes`` of the generator at git revision ``rev`` (a private copy of its modules).

    Works on both layouts: ``envs/rtw_drive/scenes/generator/`` with ``scenes/driver.py`` and ``scenes/roads.py``,
    and the earlier flat ``envs/rtw_drive/{generator,driver,roads}.py``; scene.py and vehicle.py are today's.
    """
    pkg = tmp / "rtw_gen_ref"
    (pkg / "generator").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    packaged = _git("ls-tree", "--name-only", rev, "envs/rtw_drive/scenes/generator/").split()
    if packaged:
        files = {f"generator/{Path(path).name}": path for path in packaged if path.endswith(".py")}
        files |= {f"{name}.py": f"envs/rtw_drive/scenes/{name}.py" for name in ("driver", "roads")}
    else:
        (pkg / "generator").rmdir()
        files = {f"{name}.py": f"envs/rtw_drive/{name}.py" for name in ("generator", "driver", "roads")}
    for dest, path in files.items():
        src = _git("show", f"{rev}:{path}")
        src = re.sub(r"rtw_drive\.(scenes\.)?(generator|driver|roads)\b", r"rtw_gen_ref.\2", src)
        src = re.sub(r"rtw_drive\.(scene|vehicle)\b", r"rtw_drive.scenes.\1", src)
        (pkg / dest).write_text(src)
    sys.path.insert(0, str(tmp))
    return importlib.import_module("rtw_gen_ref.generator").make_scenes


def _time(fn, suite: str, seeds: np.ndarray) -> tuple[float, float]:
    c, t = time.process_time(), time.perf_counter()
    fn(suite, seeds)
    return time.perf_counter() - t, time.process_time() - c


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="navtest", choices=list(SUITES))
    parser.add_argument("--scenes", type=int, default=None, help="first N seeds of the suite (default: all)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--compare", metavar="REV", default=None, help="also time the generator of this git revision")
    args = parser.parse_args(argv)

    seeds = suite_seeds(args.suite)[: args.scenes]
    n = len(seeds)
    command = "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(sys.argv[1:] if argv is None else argv)])
    print(f"command: {command}")
    print(f"cpu affinity: {sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 'n/a'}, BLAS threads 1")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    make_scenes(args.suite, seeds[:16])  # imports and caches warm

    if args.compare is None:
        walls, cpus = [], []
        for _ in range(args.repeats):
            w, c = _time(make_scenes, args.suite, seeds)
            walls.append(w)
            cpus.append(c)
        best_w, best_c = n / min(walls), n / min(cpus)
        print(f"{args.suite}: {n} scenes x {args.repeats} runs")
        print(f"  wall: best {best_w:.0f} scenes/s, median {n / float(np.median(walls)):.0f} scenes/s")
        print(f"  cpu:  best {best_c:.0f} scenes/s, median {n / float(np.median(cpus)):.0f} scenes/s")
        print(f"  target {TARGET:.0f} scenes/s: {'met' if best_c >= TARGET else 'NOT met'} (cpu time)")
    else:
        with tempfile.TemporaryDirectory() as tmp:
            ref = _load_revision(args.compare, Path(tmp))
            a = [s.to_dict() for s in ref(args.suite, seeds[:64])]
            b = [s.to_dict() for s in make_scenes(args.suite, seeds[:64])]
            same = json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)
            tot = {"ref": [0.0, 0.0], "new": [0.0, 0.0]}
            for _ in range(args.repeats):
                for k in range(0, n, CHUNK):
                    for name, fn in (("ref", ref), ("new", make_scenes)):
                        w, c = _time(fn, args.suite, seeds[k : k + CHUNK])
                        tot[name][0] += w
                        tot[name][1] += c
        m = n * args.repeats
        print(f"{args.suite}: {n} scenes x {args.repeats} runs, interleaved in chunks of {CHUNK}")
        for name, label in (("ref", f"generator at {args.compare}"), ("new", "current generator")):
            print(f"  {label:28s} wall {m / tot[name][0]:6.0f} scenes/s   cpu {m / tot[name][1]:6.0f} scenes/s")
        speed_w, speed_c = tot["ref"][0] / tot["new"][0], tot["ref"][1] / tot["new"][1]
        print(f"  speed-up (current / {args.compare}): wall {speed_w:.2f}x, cpu {speed_c:.2f}x")
        print(f"  identical scenes on the first 64 seeds: {same}")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
