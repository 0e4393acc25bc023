"""CommonRoad validation and scoring throughput on real scenes beside generated ones.

Prints, per file of ../shared/data/commonroad: queries (NAVSIM-style: 1.5 s of past, 4 s of future; and with
``min_past=0``), the human's scores (NC DAC EP TTC C PDMS EPDMS, x 100, the logged future scored as a plan, i.e.
tracked), and the scoring throughput on these real scenes beside generated navtest scenes (same run, same plans
per scene). Writes BEV renders of one query per file to docs/figures/commonroad_<file>.png (``--figures``).

Run (one core, one BLAS thread)::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 taskset -c 0 \
        .venv/bin/python benchmarks/bench_commonroad.py --figures
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import rtw_drive
from rtw_drive.scenes.commonroad import CommonRoadImportError, load_commonroad

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "commonroad"
COLUMNS = ("nc", "dac", "ep", "ttc", "comfort", "pdms", "epdms")


def _noisy_plans(scenes: list, g: int, rng: np.random.Generator) -> np.ndarray:
    """G plans per scene: the human plan plus lateral / longitudinal perturbations (a GRPO group's spread)."""
    human = np.stack([s.human_plan for s in scenes])[:, None]
    t = np.linspace(0.125, 1.0, 8)[None, None, :]
    plans = np.repeat(human, g, axis=1).copy()
    plans[..., 0] *= rng.uniform(0.7, 1.3, size=(len(scenes), g, 1))
    plans[..., 1] += rng.normal(0.0, 1.0, size=(len(scenes), g, 1)) * t
    return plans


def _throughput(scenes: list, g: int, repeats: int, seed: int) -> tuple[float, float]:
    rng = np.random.default_rng(seed)
    plans = _noisy_plans(scenes, g, rng)
    t0 = time.perf_counter()
    rtw_drive.score(scenes, plans)  # first call: builds the per-scene caches (proposals, geometry, human)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(repeats):
        rtw_drive.score(scenes, _noisy_plans(scenes, g, rng))
    warm = time.perf_counter() - t0
    return len(scenes) * g * repeats / warm, first


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", default=os.environ.get("RTW_COMMONROAD", str(DEFAULT_DATA)))
    parser.add_argument("--group", type=int, default=8, help="plans per scene for the throughput figure")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--figures", action="store_true", help="write docs/figures/commonroad_<file>.png")
    args = parser.parse_args(argv)
    files = sorted(Path(args.data).glob("*.xml"))
    if not files:
        print(f"no CommonRoad files in {args.data}", file=sys.stderr)
        return 1
    cmd = "OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python " + " ".join(
        ["benchmarks/bench_commonroad.py", *(argv or sys.argv[1:])]
    )
    print(f"# command: {cmd}\n")
    header = "| file | queries (1.5 s past) | queries (min_past=0) | load s | " + " | ".join(c.upper() for c in COLUMNS) + " |"
    print(header)
    print("|" + "---|" * (header.count("|") - 1))
    real: list = []
    for f in files:
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                strict = load_commonroad(f)
            except CommonRoadImportError as exc:
                strict, reason = [], str(exc).split(": ", 1)[-1]
            try:
                relaxed = load_commonroad(f, min_past=0.0)
            except CommonRoadImportError as exc:
                relaxed, reason = [], str(exc).split(": ", 1)[-1]
        load_s = time.perf_counter() - t0
        scored = strict or relaxed
        if scored:
            m = rtw_drive.score(scored, np.stack([s.human_plan for s in scored])[:, None])
            cells = " | ".join(f"{100 * m[c].mean():.1f}" for c in COLUMNS)
            real += scored
        else:
            cells = " | ".join("-" for _ in COLUMNS) + f" ({reason})"
        print(f"| {f.name} | {len(strict)} | {len(relaxed)} | {load_s:.2f} | {cells} |")
        if args.figures and scored:
            from PIL import Image

            out = ROOT / "docs" / "figures" / f"commonroad_{f.stem}.png"
            out.parent.mkdir(parents=True, exist_ok=True)
            scene = scored[len(scored) // 2]
            m1 = rtw_drive.score([scene], scene.human_plan[None, None])
            img = rtw_drive.render_bev(scene, human_score={k: float(v[0, 0]) for k, v in m1.items()},
                                       extent=(-40.0, 80.0, -60.0, 60.0), title=scene.scene_id)  # fmt: skip
            Image.fromarray(img).save(out)
    print("\nHuman rows: rows scored from strict queries (1.5 s past) where a file has any, else from min_past=0.")
    generated = rtw_drive.make_scenes("navtest", rtw_drive.suite_seeds("navtest")[: len(real)])
    real_rate, real_first = _throughput(real, args.group, args.repeats, 0)
    gen_rate, gen_first = _throughput(generated, args.group, args.repeats, 0)
    print(f"\nScoring throughput, {len(real)} scenes x {args.group} plans, {args.repeats} repeats (warm caches):")
    print(f"  CommonRoad scenes: {real_rate:,.0f} plans/s (first call incl. per-scene caches: {real_first:.2f} s)")
    print(f"  generated navtest: {gen_rate:,.0f} plans/s (first call incl. per-scene caches: {gen_first:.2f} s)")
    print(f"  ratio real / generated: {real_rate / gen_rate:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
