"""Benchmark of :class:`rtw_drive.distributed.RayScorer` (issue 13), on a local Ray, in one run:

1. throughput (plans/s) of the local scorer, and of RayScorer with 1 and 2 worker actors, on the same navtest
   scenes and plans (the human plan plus noise, 16 per scene), every cache built beforehand, in interleaved
   rounds (one call of each per round, ratios per round); the results are checked to be bit-identical to the
   local scorer's; per call also the driver's own CPU time and the round trip of a tiny call (8 plans);
2. the first call's cost (building the scenes' caches): locally, and spread over 2 actors;
3. memory per actor against scenes per actor: the resident set of one actor after building the caches of 64,
   128, 256 and 512 training scenes (cumulative), and of an empty actor;
4. the driver's own CPU time per call against the number of actors and plans per call (actors sharing the local
   CPUs: only the driver's figure counts there), fitted as a + b * actors + c * plans;
5. the projection for 100,000 scenes on N nodes derived from those figures (docs/distributed.md).

Every scorer and actor uses one BLAS thread. Wall-clock figures on a shared machine include time spent waiting
for a core (the load average is printed); CPU seconds do not.

Usage::

    python benchmarks/bench_distributed.py                      # 64 scenes x 16 plans, memory up to 512 scenes
    python benchmarks/bench_distributed.py --memory 64 128      # a quicker memory curve
    python benchmarks/bench_distributed.py --address auto       # on the cluster started with `ray start`
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import pickle  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import ray  # noqa: E402
import rtw_drive  # noqa: E402
from rtw_drive.distributed import RayScorer  # noqa: E402
from rtw_drive.scoring import score_flat  # noqa: E402

MB = 2**20


def _plans(scenes, per_scene: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(S * G, 8, 3) plans, G per scene: the human plan, then noisy variants (speed scale, drift, heading noise)."""
    t = np.arange(1, 9) / 8.0
    out = []
    for scene in scenes:
        human = np.asarray(scene.human_plan, dtype=np.float64)
        out.append(human)
        for _ in range(per_scene - 1):
            p = human.copy()
            p[:, 0] *= rng.uniform(0.5, 1.5)
            p[:, 1] += rng.normal(0.0, 1.5) * t**2
            p[:, 2] += rng.normal(0.0, 0.05, 8)
            out.append(p)
    return np.stack(out), np.repeat(np.arange(len(scenes)), per_scene)


def _timed(fn, repeats: int) -> tuple[float, float, dict]:
    """Median wall seconds and median driver CPU seconds of ``repeats`` calls; the last result."""
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    return float(np.median(walls)), float(np.median(cpus)), out


def _same(a: dict, b: dict) -> bool:
    return list(a) == list(b) and all(a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k], equal_nan=True) for k in b)


def throughput(scenes, plans, index, repeats: int, workers: list[int]) -> dict:
    """Plans/s of the local scorer and of RayScorer(k) for k in ``workers``, measured in interleaved rounds (one call
    of each per round), so that a change of the machine's load hits all of them alike; the ratios are per round."""
    n = len(plans)
    out: dict = {"plans_per_call": n, "scenes": len(scenes), "rounds": repeats}
    w = time.perf_counter()
    expected = score_flat(scenes, plans, index)
    out["local_first_call_s"] = time.perf_counter() - w
    scorers: dict[str, RayScorer] = {}
    try:
        for k in workers:  # half a CPU per actor, so that every scorer's actors live at once
            scorer = scorers[f"ray_{k}"] = RayScorer(k, num_cpus=0.5)
            w = time.perf_counter()
            scorer.prepare(scenes)
            out[f"ray_{k}"] = {"first_call_s": time.perf_counter() - w}
            out[f"ray_{k}"]["bit_identical"] = _same(scorer.score_flat(scenes, plans, index), expected)
        calls = {"local": lambda: score_flat(scenes, plans, index)}
        calls.update({name: (lambda s=s: s.score_flat(scenes, plans, index)) for name, s in scorers.items()})
        actor_cpu0 = {name: sum(a["cpu_seconds"] for a in s.stats()) for name, s in scorers.items()}
        wall = {name: [] for name in calls}
        cpu = {name: [] for name in calls}
        for _ in range(repeats):
            for name, fn in calls.items():
                t_wall, t_cpu, _ = _timed(fn, 1)
                wall[name].append(t_wall)
                cpu[name].append(t_cpu)
        out["local"] = {
            "plans_per_s": n / float(np.median(wall["local"])),
            "best_plans_per_s": n / min(wall["local"]),
            "cpu_s_per_call": float(np.median(cpu["local"])),
        }
        for name, scorer in scorers.items():
            actor_cpu = (sum(a["cpu_seconds"] for a in scorer.stats()) - actor_cpu0[name]) / repeats
            tiny, _, _ = _timed(lambda s=scorer: s.score_flat(scenes, plans[:8], index[:8]), 20)
            out[name].update(
                plans_per_s=n / float(np.median(wall[name])),
                best_plans_per_s=n / min(wall[name]),
                ratio=float(np.median(np.array(wall["local"]) / np.array(wall[name]))),
                driver_cpu_s_per_call=float(np.median(cpu[name])),
                actor_cpu_s_per_call=actor_cpu,
                tiny_call_s=tiny,
            )
    finally:
        for scorer in scorers.values():
            scorer.close()
    return out


def driver_cost(scenes, per_scene: list[int], workers: list[int], num_cpus: float, repeats: int) -> dict:
    """The driver's CPU seconds per call against actors and plans per call, fitted as a + b * actors + c * plans.

    Actors share ``num_cpus`` here, so only the driver's figure (its own process) is meaningful, not the wall time.
    """
    rows = []
    for k in workers:
        with RayScorer(k, num_cpus=num_cpus / k) as scorer:
            scorer.prepare(scenes)
            for g in per_scene:
                plans, index = _plans(scenes, g, np.random.default_rng(1))
                scorer.score_flat(scenes, plans, index)
                _, cpu, _ = _timed(lambda s=scorer, p=plans, i=index: s.score_flat(scenes, p, i), repeats)
                rows.append({"actors": k, "plans": len(plans), "driver_cpu_s": cpu})
    x = np.array([[1.0, r["actors"], r["plans"]] for r in rows])
    coef, *_ = np.linalg.lstsq(x, np.array([r["driver_cpu_s"] for r in rows]), rcond=None)
    return {"rows": rows, "per_call_s": float(coef[0]), "per_actor_s": float(coef[1]), "per_plan_s": float(coef[2])}


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / MB


def memory(sizes: list[int]) -> dict:
    """Resident memory of one actor after building the caches of the first n training scenes, n in ``sizes``."""
    seeds = rtw_drive.suite_seeds("train")[: max(sizes)]
    before = _rss_mb()
    scenes = rtw_drive.make_scenes("train", seeds)
    driver_mb = (_rss_mb() - before) / len(scenes)  # the scenes as the driver holds them (no caches)
    rows = []
    with RayScorer(1) as scorer:
        empty = scorer.stats()[0]["rss_bytes"]
        done = 0
        for n in sorted(sizes):
            w = time.perf_counter()
            build = scorer.prepare(scenes[done:n])
            wall = time.perf_counter() - w
            done = n
            rows.append({"scenes": n, "rss_mb": scorer.stats()[0]["rss_bytes"] / MB, "build_s": build, "wall_s": wall})
    x = np.array([r["scenes"] for r in rows], dtype=np.float64)
    y = np.array([r["rss_mb"] for r in rows])
    slope, intercept = np.polyfit(x, y, 1) if len(rows) > 1 else (np.nan, np.nan)
    pickled = np.mean([len(pickle.dumps(s, protocol=pickle.HIGHEST_PROTOCOL)) for s in scenes]) / MB
    build_per_scene = sum(r["build_s"] for r in rows) / max(sizes)
    return {
        "empty_actor_mb": empty / MB,
        "rows": rows,
        "mb_per_scene": float(slope),
        "intercept_mb": float(intercept),
        "pickled_scene_mb": float(pickled),
        "driver_mb_per_scene": float(driver_mb),
        "build_s_per_scene": build_per_scene,
    }


def projection(result: dict, total: int, cores: int, node_gb: float, nodes: list[int], call: int) -> list[dict]:
    """``total`` scenes on N nodes of ``cores`` actors each, scoring calls of ``call`` plans, from the measured
    figures (the assumptions are in docs/distributed.md)."""
    mem, thr, drv = result["memory"], result["throughput"], result["driver"]
    rate = thr["ray_1"]["best_plans_per_s"]  # one actor with a core to itself (the least-contended round)
    round_trip = min(thr[k]["tiny_call_s"] for k in thr if k.startswith("ray_"))
    rows = []
    for n in nodes:
        actors = n * cores
        per_actor = total / actors
        actor_mb = mem["intercept_mb"] + mem["mb_per_scene"] * per_actor
        driver = drv["per_call_s"] + drv["per_actor_s"] * actors + drv["per_plan_s"] * call
        seconds = driver + round_trip + call / actors / rate
        rows.append(
            {
                "nodes": n,
                "actors": actors,
                "scenes_per_actor": per_actor,
                "actor_gb": actor_mb / 1024,
                "node_gb": actor_mb * cores / 1024,
                "fits": actor_mb * cores / 1024 <= node_gb,
                "build_min": mem["build_s_per_scene"] * per_actor / 60,
                "driver_s": driver,
                "call_s": seconds,
                "plans_per_s": call / seconds,
            }
        )
    return rows


def report(result: dict) -> str:
    thr, mem = result["throughput"], result["memory"]
    lines = [
        f"command: {result['command']}",
        f"load average at start: {result['load']}",
        "",
        f"## Throughput ({thr['plans_per_call']} plans on {thr['scenes']} navtest scenes per call, caches built)",
        "",
        f"{thr['rounds']} interleaved rounds; plans/s is the median round (best round in brackets); the ratio to the local "
        "scorer is the median of the per-round ratios.",
        "",
        "| scorer | plans/s | vs local | driver CPU s / call | actors' CPU s / call | 8-plan call (ms) | bit-identical |",
        "|---|---|---|---|---|---|---|",
        f"| local | {thr['local']['plans_per_s']:.0f} ({thr['local']['best_plans_per_s']:.0f}) | 1.00 | "
        f"{thr['local']['cpu_s_per_call']:.3f} | - | - | - |",
    ]
    for key in (k for k in thr if k.startswith("ray_")):
        r = thr[key]
        lines.append(
            f"| RayScorer({key[4:]}) | {r['plans_per_s']:.0f} ({r['best_plans_per_s']:.0f}) | {r['ratio']:.2f} | "
            f"{r['driver_cpu_s_per_call']:.3f} | {r['actor_cpu_s_per_call']:.3f} | {1000 * r['tiny_call_s']:.1f} | "
            f"{r['bit_identical']} |"
        )
    lines += ["", "First call (caches built): local {:.1f} s".format(thr["local_first_call_s"])]
    for key in (k for k in thr if k.startswith("ray_")):
        lines[-1] += f", RayScorer({key[4:]}) {thr[key]['first_call_s']:.1f} s"
    lines += [
        "",
        "## Memory of one actor against the scenes it holds (train scenes, caches built)",
        "",
        "| scenes | actor RSS (MB) | build s |",
        "|---|---|---|",
        f"| 0 | {mem['empty_actor_mb']:.0f} | - |",
    ]
    lines += [f"| {r['scenes']} | {r['rss_mb']:.0f} | {r['build_s']:.1f} |" for r in mem["rows"]]
    lines += [
        "",
        f"Fit: {mem['intercept_mb']:.0f} MB + {mem['mb_per_scene']:.3f} MB per scene; cache build "
        f"{mem['build_s_per_scene']:.3f} s per scene; a pickled scene (what the driver holds and sends once) "
        f"{mem['pickled_scene_mb']:.3f} MB",
        "",
        f"The driver holds {mem['driver_mb_per_scene']:.3f} MB per scene (RSS growth while generating them, no caches)",
        "",
        "## The driver's CPU per call (actors sharing the local CPUs; only the driver's own time counts here)",
        "",
        "| actors | plans per call | driver CPU s |",
        "|---|---|---|",
    ]
    drv = result["driver"]
    lines += [f"| {r['actors']} | {r['plans']} | {r['driver_cpu_s']:.4f} |" for r in drv["rows"]]
    lines += [
        "",
        f"Fit: {1000 * drv['per_call_s']:.2f} ms + {1000 * drv['per_actor_s']:.2f} ms per actor + "
        f"{1e6 * drv['per_plan_s']:.2f} us per plan",
        "",
        f"## Projection: {result['total']} scenes, {result['cores']} actors per node, {result['node_gb']:g} GB per node, "
        f"calls of {result['call']} plans",
        "",
        "| nodes | actors | scenes / actor | GB / actor | GB / node | fits | cache build (min) | driver s / call | "
        "s / call | plans/s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['nodes']} | {r['actors']} | {r['scenes_per_actor']:.0f} | {r['actor_gb']:.2f} | {r['node_gb']:.1f} | "
        f"{'yes' if r['fits'] else 'no'} | {r['build_min']:.1f} | {r['driver_s']:.3f} | {r['call_s']:.3f} | "
        f"{r['plans_per_s']:.0f} |"
        for r in result["projection"]
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=64, help="navtest scenes for the throughput runs")
    parser.add_argument("--plans-per-scene", type=int, default=16)
    parser.add_argument("--repeats", type=int, default=10, help="interleaved rounds (and calls per driver figure)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--memory", type=int, nargs="+", default=[64, 128, 256, 512], help="scenes per actor")
    parser.add_argument("--address", default="local", help="Ray address (default: a new local Ray)")
    parser.add_argument("--num-cpus", type=int, default=2, help="CPUs of the local Ray")
    parser.add_argument("--total", type=int, default=100_000, help="scenes of the projection")
    parser.add_argument("--cores", type=int, default=16, help="actors per node in the projection")
    parser.add_argument("--node-gb", type=float, default=64.0, help="memory per node in the projection")
    parser.add_argument("--nodes", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--call", type=int, default=65_536, help="plans per scoring call in the projection")
    parser.add_argument("--driver-workers", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args(argv)

    result: dict = {"command": shlex.join([sys.executable, *sys.argv]), "load": os.getloadavg()}
    ray.init(address=args.address, num_cpus=args.num_cpus if args.address == "local" else None, log_to_driver=False)
    try:
        scenes = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[: args.scenes])
        plans, index = _plans(scenes, args.plans_per_scene, np.random.default_rng(0))
        result["throughput"] = throughput(scenes, plans, index, args.repeats, args.workers)
        result["driver"] = driver_cost(scenes, [16, 64], args.driver_workers, args.num_cpus, 3)
        result["memory"] = memory(args.memory)
    finally:
        ray.shutdown()
    result.update(total=args.total, cores=args.cores, node_gb=args.node_gb, call=args.call)
    result["projection"] = projection(result, args.total, args.cores, args.node_gb, args.nodes, args.call)
    print(report(result))
    if args.json:
        with open(args.json + ".tmp", "w") as f:
            json.dump(result, f, indent=1, default=float)
        os.replace(args.json + ".tmp", args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
