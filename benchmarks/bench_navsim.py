"""NAVSIM metric caches: load times, memory per scene, PDM-score throughput, and conformance per key.

On the fixture caches of tests/data/navsim (64 scenes per version, 768 plans), per version:

1. load: the pickles unpickled and converted (``cache_dir=False``) against the second load from the on-disk scene
   store (content-hash keyed), alternating, ``--repeats`` times each; the median ratio;
2. memory per scene: the growth of the process's resident set (and of Python's traced allocations) over loading
   the scenes and building their scoring caches, divided by the scene count;
3. plans/s: ``rtw_drive.navsim_pdm_score`` on all 768 plans in one call, first call (unpickle + convert + build the
   scene caches + score) and warm (the same call again), against the release's pattern (each plan's cache read,
   decompressed and unpickled anew, the scene rebuilt and the plan scored alone), re-implemented here with this
   project's loader and scorer on ``--per-call`` plans (it is slow);
4. conformance: per key, the plans of the fixture whose score equals NAVSIM's (tolerances of docs/navsim.md).

Run on one core with one BLAS thread (the figures are per core)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c 0 nice -n 10 \\
        .venv/bin/python benchmarks/bench_navsim.py
"""

from __future__ import annotations

import argparse
import gc
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import rtw_drive  # noqa: E402
from navsim_expected import DATA, agreement, expected, plans_of  # noqa: E402
from rtw_drive.scenes.navsim import NavsimScorer, load_metric_caches  # noqa: E402
from rtw_drive.scenes.navsim.loader import decode, read_bytes  # noqa: E402
from rtw_drive.scoring import score_flat  # noqa: E402


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    import resource

    return pages * resource.getpagesize() / 2**20


def bench_load(version: str, repeats: int) -> dict:
    csv_path = DATA / expected()["metadata_csv"][version]
    with tempfile.TemporaryDirectory() as store:
        load_metric_caches(csv_path, cache_dir=store)  # fill the store
        cold, warm = [], []
        for _ in range(repeats):
            t = time.perf_counter()
            load_metric_caches(csv_path, cache_dir=False)
            cold.append(time.perf_counter() - t)
            t = time.perf_counter()
            load_metric_caches(csv_path, cache_dir=store)
            warm.append(time.perf_counter() - t)
    ratios = [c / w for c, w in zip(cold, warm, strict=True)]
    return {"unpickle_s": statistics.median(cold), "store_s": statistics.median(warm), "ratio": statistics.median(ratios)}


def bench_memory(version: str) -> dict:
    """In a fresh process (the resident set of this one already holds what earlier steps freed)."""
    import json
    import subprocess

    out = subprocess.run([sys.executable, __file__, "--memory-child", version], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _memory(version: str) -> dict:
    csv_path = DATA / expected()["metadata_csv"][version]
    warm_up = load_metric_caches(DATA / expected()["caches"][0]["files"][version], cache_dir=False)
    NavsimScorer(warm_up)(np.zeros((1, 8, 3)))  # the modules loading and scoring import, outside the measurement
    gc.collect()
    rss0 = _rss_mb()
    tracemalloc.start()
    scenes = load_metric_caches(csv_path, cache_dir=False)
    loaded = tracemalloc.get_traced_memory()[0]
    rss1 = _rss_mb()
    NavsimScorer(scenes)(np.zeros((len(scenes), 8, 3)))  # builds every scene's scoring cache
    built = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    rss2 = _rss_mb()
    n = len(scenes)
    return {
        "scene_rss_kb": (rss1 - rss0) * 1024 / n,
        "with_cache_rss_kb": (rss2 - rss0) * 1024 / n,
        "scene_traced_kb": loaded / 1024 / n,
        "with_cache_traced_kb": built / 1024 / n,
    }


def bench_throughput(version: str, per_call: int) -> dict:
    exp = expected()
    recs = exp["caches"]
    tokens = [r["token"] for r in recs for _ in r["plans"]]
    plans = np.concatenate([plans_of(r) for r in recs])
    path = DATA / exp["metadata_csv"][version]
    t = time.perf_counter()
    scorer = NavsimScorer(path, cache_dir=False)
    scorer(plans, tokens)
    first = time.perf_counter() - t
    warm = []
    for _ in range(3):
        t = time.perf_counter()
        scorer(plans, tokens)
        warm.append(time.perf_counter() - t)
    # the release's pattern: per plan, read + decompress + unpickle the token's cache, build, score one plan
    files = {r["token"]: DATA / r["files"][version] for r in recs}
    step = max(1, len(tokens) // per_call)
    picks = list(range(0, len(tokens), step))[:per_call]
    t = time.perf_counter()
    for i in picks:
        p = files[tokens[i]]
        scene = decode(read_bytes(p), p)
        score_flat([scene], plans[i : i + 1], np.zeros(1, dtype=np.int64))
    per_call_s = (time.perf_counter() - t) / len(picks)
    return {
        "n": len(tokens),
        "first_plans_s": len(tokens) / first,
        "warm_plans_s": len(tokens) / statistics.median(warm),
        "per_call_plans_s": 1.0 / per_call_s,
        "per_call_n": len(picks),
    }


def conformance(version: str) -> dict:
    exp = expected()
    recs = exp["caches"]
    scenes = {s.scene_id: s for s in load_metric_caches(DATA / exp["metadata_csv"][version], cache_dir=False)}
    results = [rtw_drive.score(scenes[r["token"]], plans_of(r)) for r in recs]
    return agreement(version, recs, results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--versions", nargs="+", default=["v1_1", "v2"], choices=["v1_1", "v2"])
    parser.add_argument("--repeats", type=int, default=3, help="load timings per mode (alternating)")
    parser.add_argument("--per-call", type=int, default=32, help="plans scored with the per-call unpickling pattern")
    parser.add_argument("--skip", nargs="*", default=[], choices=["load", "memory", "throughput", "conformance"])
    parser.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        import json

        print(json.dumps(_memory(args.memory_child)))
        return
    for version in args.versions:
        print(f"## {version}")
        if "load" not in args.skip:
            r = bench_load(version, args.repeats)
            print(f"load 64 caches: unpickle + convert {r['unpickle_s']:.2f} s, from the store {r['store_s']:.3f} s, "
                  f"ratio {r['ratio']:.1f}x (median of {args.repeats})")  # fmt: skip
        if "memory" not in args.skip:
            r = bench_memory(version)
            print(f"memory per scene: {r['scene_rss_kb']:.0f} kB RSS ({r['scene_traced_kb']:.0f} kB traced) as loaded, "
                  f"{r['with_cache_rss_kb']:.0f} kB RSS ({r['with_cache_traced_kb']:.0f} kB traced) with its scoring "
                  "cache")  # fmt: skip
        if "throughput" not in args.skip:
            r = bench_throughput(version, args.per_call)
            print(f"plans/s ({r['n']} plans, one call): first call {r['first_plans_s']:.1f}, warm {r['warm_plans_s']:.0f}; "
                  f"per-call unpickling {r['per_call_plans_s']:.2f} ({r['per_call_n']} plans); warm / per-call "
                  f"{r['warm_plans_s'] / r['per_call_plans_s']:.0f}x, first / per-call "
                  f"{r['first_plans_s'] / r['per_call_plans_s']:.1f}x")  # fmt: skip
        if "conformance" not in args.skip:
            print("| key | plans agreeing | share |\n|---|---|---|")
            for key, (ok, n, misses) in conformance(version).items():
                print(f"| {key} | {ok} / {n} | {100 * ok / n:.2f} % |" + (f" first misses: {misses[:2]}" if misses else ""))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
