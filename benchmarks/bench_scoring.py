"""Benchmark of the batched scorer on one core: the shape matrix, side by side with an earlier commit.

For each call shape "scenes x plans per scene" (default 1x8, 8x8, 64x1, 64x8, 8x64, 512x8, 64x64) it scores
navtest scenes with the human plan plus noisy variants (as a sampling policy would produce), full PDMS + EPDMS
with tracking, the per-scene caches already built (warm), and reports plans/s, ms per call and us per plan. Each
call draws a new random set of scenes from a set of 512 (a training step scores a new subset of its scene set every
call); the scorer's scene pool holds all 512 before timing (``rtw_drive.scoring.pool_scenes``), as it comes to hold
a training run's scene set after its first steps, so a call gathers no per-call view (before the pool, every call
built one).

``--compare COMMIT`` runs the same matrix on that commit's tree (exported with ``git archive`` into a temporary
folder) in a separate process, alternating the two trees ``--rounds`` times, and reports the medians and the ratio
per shape. Every worker process pins itself to one CPU and one BLAS thread before importing numpy. Figures are per
CPU second of the worker (on a shared machine the wall-clock figure includes waiting for the core; both are
printed).

``--scenes-from PATH`` scores scenes read from a NAVSIM metric cache instead of navtest; it needs
``rtw_drive.load_metric_caches`` (the NAVSIM-cache importer), and stops with a message where that is missing.

``--extras`` adds, for the current tree only, the first-call cost of the caches, the per-plan shapely reference and
the speed-up over it, the peak memory of a 4,096-plan call and the scene generation rate.

Usage::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c 0 \\
        python benchmarks/bench_scoring.py --compare 710775c
    python benchmarks/bench_scoring.py --shapes 8x8 512x8 --rounds 3
    python benchmarks/bench_scoring.py --extras
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import argparse  # noqa: E402
import json  # noqa: E402
import shlex  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
SHAPES = ("1x8", "8x8", "64x1", "64x8", "8x64", "512x8", "64x64")
POOL = 512


def _parse_shape(text: str) -> tuple[int, int]:
    try:
        s, g = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"shape must be SCENESxPLANS such as 8x8, got {text!r}") from None
    if s < 1 or g < 1 or s > POOL:
        raise argparse.ArgumentTypeError(f"shape {text!r}: scenes must be in [1, {POOL}] and plans >= 1")
    return s, g


def _plans(scenes, n_plans: int, rng: np.random.Generator) -> np.ndarray:
    """(S, G, 8, 3): the human plan, then noisy variants (speed scale, lateral drift, heading noise)."""
    out = np.zeros((len(scenes), n_plans, 8, 3))
    t = np.arange(1, 9) / 8.0
    for i, scene in enumerate(scenes):
        human = np.asarray(scene.human_plan, dtype=np.float64)
        out[i, 0] = human
        for g in range(1, n_plans):
            p = human.copy()
            p[:, 0] *= rng.uniform(0.5, 1.5)
            p[:, 1] += rng.normal(0.0, 1.5) * t**2
            p[:, 2] += rng.normal(0.0, 0.05, 8)
            out[i, g] = p
    return out


def _load_scenes(scenes_from: str | None, n: int) -> list:
    if scenes_from is None:
        from rtw_drive.scenes.generator import make_scenes, suite_seeds

        return make_scenes("navtest", suite_seeds("navtest")[:n])
    import rtw_drive

    loader = getattr(rtw_drive, "load_metric_caches", None)
    if loader is None:
        raise SystemExit("--scenes-from needs rtw_drive.load_metric_caches (the NAVSIM metric-cache importer), "
                         "which this tree does not have")  # fmt: skip
    return list(loader(scenes_from))[:n]


def _worker(args: argparse.Namespace) -> dict:
    """Time every shape in this process (the tree on PYTHONPATH); returns {shape: {...}} as JSON-able floats."""
    from rtw_drive import scoring

    pool = _load_scenes(args.scenes_from, POOL)
    for scene in pool:
        scoring.get_cache(scene).variant(True)  # warm: maps, agents, PDM-Closed reference, human scores
    if hasattr(scoring, "pool_scenes"):  # steady state: the scene set pooled (trees before it had no pool)
        scoring.pool_scenes(pool)
    rng = np.random.default_rng(0)
    results = {}
    for text in args.shapes:
        s, g = _parse_shape(text)
        s = min(s, len(pool))
        n_calls = max(2, -(-args.plans // (s * g)))
        calls = []
        for _ in range(n_calls):
            pick = rng.permutation(len(pool))[:s]  # a new scene set (and order) every call
            scenes = [pool[i] for i in pick]
            calls.append((scenes, _plans(scenes, g, rng)))

        def run(calls=calls) -> None:
            for scenes, plans in calls:
                scoring.score(scenes, plans)

        run()  # warm-up: first-use allocations, packed rows
        walls, cpus = [], []
        for _ in range(args.repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            run()
            walls.append(time.perf_counter() - w0)
            cpus.append(time.process_time() - c0)
        n_plans = n_calls * s * g
        cpu, wall = float(np.median(cpus)), float(np.median(walls))
        results[text] = {"plans": n_plans, "calls": n_calls, "cpu": cpu, "wall": wall}
    return results


def _export(commit: str) -> tuple[str, str]:
    """The tree of ``commit`` in a temporary folder (git archive); returns (folder, short hash)."""
    short = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", commit], check=True, capture_output=True,
                           text=True).stdout.strip()  # fmt: skip
    folder = tempfile.mkdtemp(prefix=f"bench_scoring_{short}_")
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", commit], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", folder], input=archive, check=True)
    return folder, short


def _run_tree(tree: str, args: argparse.Namespace) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree, os.path.join(tree, "envs")]))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--shapes", *args.shapes, "--plans", str(args.plans),
           "--repeats", str(args.repeats)]  # fmt: skip
    if args.scenes_from:
        cmd += ["--scenes-from", args.scenes_from]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, cwd=tempfile.gettempdir()).stdout
    return json.loads(out.strip().splitlines()[-1])


def _extras(reference_plans: int, gen_scenes: int) -> None:
    """First-call cost, the per-plan reference, peak memory and scene generation (current tree)."""
    import resource
    import tracemalloc

    from rtw_drive import scoring
    from rtw_drive.scenes.generator import make_scenes, suite_seeds
    from rtw_drive.scoring.reference import reference_score

    seeds = suite_seeds("navtest")
    scenes = make_scenes("navtest", seeds[:POOL])
    rng = np.random.default_rng(0)
    plans = _plans(scenes, 8, rng)
    w0, c0 = time.perf_counter(), time.process_time()
    for scene in scenes:
        scoring.get_cache(scene).variant(True)
    cache_wall, cache_cpu = time.perf_counter() - w0, time.process_time() - c0
    tracemalloc.start()
    scoring.score(scenes, plans)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    c0 = time.process_time()
    scoring.score(scenes, plans)
    batched = (time.process_time() - c0) / plans[:, :, 0, 0].size
    flat, k = plans.reshape(-1, 8, 3), min(reference_plans, plans[:, :, 0, 0].size)
    pick = rng.choice(len(flat), size=k, replace=False)
    c0 = time.process_time()
    for j in pick:
        reference_score(scenes[j // 8], flat[j])
    ref_cpu = (time.process_time() - c0) / k
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    w0 = time.perf_counter()
    make_scenes("navtest", seeds[:gen_scenes])
    gen = gen_scenes / (time.perf_counter() - w0)
    print(f"first-call cost:        {1e3 * cache_wall / len(scenes):8.1f} ms/scene wall {1e3 * cache_cpu / len(scenes):8.1f} "
          f"ms/scene cpu (once per scene, cached)")  # fmt: skip
    print(f"reference (per plan):   {1.0 / ref_cpu:8.1f} plans/s cpu ({k} plans); batched 512x8 {1.0 / batched:,.0f} "
          f"plans/s cpu: {ref_cpu / batched:,.0f}x")  # fmt: skip
    print(f"peak memory scoring {plans[:, :, 0, 0].size} plans at once: {peak / 2**20:.0f} MiB (tracemalloc), "
          f"process peak RSS {rss:.0f} MiB")  # fmt: skip
    print(f"scene generation:       {gen:8.0f} scenes/s wall ({gen_scenes} navtest)")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), help="call shapes SCENESxPLANS")
    parser.add_argument("--compare", default=None, metavar="COMMIT", help="also time this commit's tree, alternating")
    parser.add_argument("--rounds", type=int, default=2, help="alternations of the trees; medians are reported")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per shape in a worker (median)")
    parser.add_argument("--plans", type=int, default=4096, help="plans per timed run of a shape (whole calls)")
    parser.add_argument("--scenes-from", default=None, metavar="PATH",
                        help="NAVSIM metric cache to read scenes from (needs rtw_drive.load_metric_caches)")  # fmt: skip
    parser.add_argument("--extras", action="store_true", help="also first-call cost, reference, memory, generation")
    parser.add_argument("--reference-plans", type=int, default=48, help="plans scored by the per-plan reference (--extras)")
    parser.add_argument("--gen-scenes", type=int, default=1024, help="scenes generated for the generation rate (--extras)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.scenes_from is not None:  # the workers run in a temporary folder
        args.scenes_from = os.path.abspath(args.scenes_from)
    for text in args.shapes:
        _parse_shape(text)
    if args.worker:
        print(json.dumps(_worker(args)))
        return
    command = "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    print(f"command: {command}")
    print(f"cpu affinity: {sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 'n/a'}, "
          f"load average: {os.getloadavg()[0]:.2f}")  # fmt: skip
    git_head = ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"]
    head = subprocess.run(git_head, capture_output=True, text=True).stdout.strip()
    trees = [("this tree" + (f" ({head})" if head else ""), str(ROOT))]
    cleanup = None
    if args.compare:
        folder, short = _export(args.compare)
        trees.append((short, folder))
        cleanup = folder
    runs: dict[str, list[dict]] = {name: [] for name, _ in trees}
    try:
        for _ in range(args.rounds):
            for name, tree in trees:
                runs[name].append(_run_tree(tree, args))
    finally:
        if cleanup:
            subprocess.run(["rm", "-rf", cleanup], check=False)

    def med(name: str, shape: str, key: str) -> float:
        return float(np.median([r[shape][key] for r in runs[name]]))

    source = f"scenes from {args.scenes_from}" if args.scenes_from else "navtest"
    print(f"{source}, human plan + noise, full PDMS + EPDMS with tracking, caches warm, a new scene set every call; "
          f"median of {args.rounds} alternating rounds x {args.repeats} runs; per CPU second (wall in brackets)")  # fmt: skip
    names = [n for n, _ in trees]
    cols = " | ".join(f"{n}: plans/s | ms/call | us/plan" for n in names)
    print(f"| scenes x plans | {cols} |" + (f" {names[0]} / {names[1]} |" if len(names) > 1 else ""))
    print("|---|" + "---:|" * (3 * len(names)) + ("---:|" if len(names) > 1 else ""))
    for shape in args.shapes:
        cells, rates = [], []
        for name in names:
            plans, calls = runs[name][0][shape]["plans"], runs[name][0][shape]["calls"]
            cpu, wall = med(name, shape, "cpu"), med(name, shape, "wall")
            rates.append(plans / cpu)
            cells.append(f"{plans / cpu:,.0f} ({plans / wall:,.0f}) | {1e3 * cpu / calls:.1f} | {1e6 * cpu / plans:.0f}")
        ratio = f" {rates[0] / rates[1]:.2f}x |" if len(rates) > 1 else ""
        print(f"| {shape.replace('x', ' x ')} | " + " | ".join(cells) + " |" + ratio)
    if args.extras:
        _extras(args.reference_plans, args.gen_scenes)


if __name__ == "__main__":
    main()
