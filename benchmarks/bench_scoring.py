"""Benchmark of the batched scorer (issue 2, "Performance"), on one core.

Measures, in one run, on navtest scenes with 8 plans per scene (the human plan plus noise, as a sampling
policy would produce), full PDMS + EPDMS with tracking:

1. batched throughput (plans/s) with the per-scene caches already built, and the first-call cost of
   building them (per scene);
2. the per-plan reference scorer (``rtw_drive.scoring.reference.reference_score``) on a subset of the same plans,
   and the speed-up ratio;
3. peak memory while scoring 4,096 plans at once (tracemalloc peak of that call, and the process's peak
   resident set size);
4. scene generation speed (``rtw_drive.make_scenes``).

The process pins itself to one CPU and one BLAS thread before importing numpy. Throughputs are given both
per wall-clock second and per CPU second of this process: on a shared machine the wall-clock figure
includes time spent waiting for the core, the CPU figure does not (the load average is printed).

Usage::

    python benchmarks/bench_scoring.py                 # 512 navtest scenes (4,096 plans)
    python benchmarks/bench_scoring.py --scenes 1024   # the whole navtest split
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

import argparse  # noqa: E402
import resource  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402

import numpy as np  # noqa: E402
from rtw_drive import scoring  # noqa: E402
from rtw_drive.scenes.generator import make_scenes, suite_seeds  # noqa: E402
from rtw_drive.scoring.batch import _BATCHES  # noqa: E402

PLANS_PER_SCENE = 8


def _plans(scenes, rng: np.random.Generator) -> np.ndarray:
    """(S, 8, 8, 3): the human plan, then noisy variants (speed scale, lateral drift, heading noise)."""
    out = np.zeros((len(scenes), PLANS_PER_SCENE, 8, 3))
    t = np.arange(1, 9) / 8.0
    for i, scene in enumerate(scenes):
        human = scene.human_plan
        out[i, 0] = human
        for g in range(1, PLANS_PER_SCENE):
            p = human.copy()
            p[:, 0] *= rng.uniform(0.5, 1.5)
            p[:, 1] += rng.normal(0.0, 1.5) * t**2
            p[:, 2] += rng.normal(0.0, 0.05, 8)
            out[i, g] = p
    return out


def _timed(fn, repeats: int) -> tuple[float, float]:
    """(wall s, cpu s) per call: the best of ``repeats`` calls after a warm-up (as ``timeit`` reports)."""
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return min(walls), min(cpus)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=512, help="navtest scenes (8 plans each)")
    parser.add_argument("--reference-plans", type=int, default=48, help="plans scored by the per-plan reference")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls; the best one is reported")
    parser.add_argument("--gen-scenes", type=int, default=1024, help="scenes generated for the generation timing")
    args = parser.parse_args(argv)
    command = "python " + " ".join(shlex.quote(a) for a in [sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    print(f"command: {command}")
    print(f"cpu affinity: {sorted(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 'n/a'}, "
          f"load average: {os.getloadavg()[0]:.2f}")  # fmt: skip

    seeds = suite_seeds("navtest")
    scenes = make_scenes("navtest", seeds[: args.scenes])
    rng = np.random.default_rng(0)
    plans = _plans(scenes, rng)
    n_plans = plans.shape[0] * plans.shape[1]

    # 1. first call: the per-scene caches (map masks, PDM-Closed reference, human trajectory's scores)
    w0, c0 = time.perf_counter(), time.process_time()
    for scene in scenes:
        scoring.get_cache(scene).variant(True)  # maps, agents, PDM-Closed reference, human scores
    cache_wall, cache_cpu = time.perf_counter() - w0, time.process_time() - c0

    # 3. peak memory while scoring all plans at once
    tracemalloc.start()
    scoring.score(scenes, plans)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    # 1. steady-state throughput (caches built)
    wall, cpu = _timed(lambda: scoring.score(scenes, plans), args.repeats)
    # the same scenes in a new order: the gathered per-call view is rebuilt (no reuse across calls)
    perm = rng.permutation(len(scenes))
    scenes_perm = [scenes[i] for i in perm]
    plans_perm = plans[perm]
    wall_cold, cpu_cold = _timed(lambda: (_BATCHES.clear(), scoring.score(scenes_perm, plans_perm)), args.repeats)

    # 2. the per-plan reference on a subset of the same plans
    from rtw_drive.scoring.reference import reference_score

    k = min(args.reference_plans, n_plans)
    flat = plans.reshape(-1, 8, 3)
    owner = np.repeat(np.arange(len(scenes)), PLANS_PER_SCENE)
    pick = rng.choice(n_plans, size=k, replace=False)
    w0, c0 = time.perf_counter(), time.process_time()
    for j in pick:
        reference_score(scenes[owner[j]], flat[j])
    ref_wall, ref_cpu = (time.perf_counter() - w0) / k, (time.process_time() - c0) / k
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB -> MiB on Linux

    # 4. scene generation (last, so that its garbage does not sit in the heap during the timings above)
    gen_seeds = seeds[: args.gen_scenes]
    w0, c0 = time.perf_counter(), time.process_time()
    make_scenes("navtest", gen_seeds)
    gen_wall, gen_cpu = time.perf_counter() - w0, time.process_time() - c0

    n_s = len(scenes)
    rows = [
        f"scenes: {n_s} navtest, plans: {n_plans} ({PLANS_PER_SCENE} per scene), full PDMS + EPDMS with tracking",
        f"batched scorer:        {n_plans / wall:10.0f} plans/s wall   {n_plans / cpu:10.0f} plans/s cpu   (caches built)",
        f"  per-call view fresh: {n_plans / wall_cold:10.0f} plans/s wall   {n_plans / cpu_cold:10.0f} plans/s cpu",
        f"first-call cost:       {1e3 * cache_wall / n_s:10.1f} ms/scene wall "
        f"{1e3 * cache_cpu / n_s:10.1f} ms/scene cpu   (once per scene, cached)",
        f"reference (per plan):  {1.0 / ref_wall:10.1f} plans/s wall   {1.0 / ref_cpu:10.1f} plans/s cpu   ({k} plans)",
        f"speed-up vs reference: {ref_wall / (wall_cold / n_plans):10.0f}x wall        "
        f"{ref_cpu / (cpu_cold / n_plans):10.0f}x cpu   (fresh per-call view)",
        f"peak memory scoring {n_plans} plans at once: {peak / 2**20:.0f} MiB (tracemalloc), process peak RSS {rss:.0f} MiB",
        f"scene generation:      {len(gen_seeds) / gen_wall:10.0f} scenes/s wall  "
        f"{len(gen_seeds) / gen_cpu:10.0f} scenes/s cpu",
    ]
    print("\n".join(rows))


if __name__ == "__main__":
    main()
