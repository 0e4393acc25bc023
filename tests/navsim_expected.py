"""Shared by the NAVSIM conformance tests and benchmarks/bench_navsim.py: the fixture's expected values
(tests/data/navsim/expected.json.gz, computed by NAVSIM's released code) and the per-key agreement of our scores.

Keys and tolerances are the issue's (docs/navsim.md, "Conformance"): v1.1 NC, DAC, TTC, C exactly, EP and PDMS
within 1e-6; v2 NC, DAC, DDC, TLC, TTC, LK, HC exactly, EP and EPDMS (human filter on, EC's weight dropped for
one frame) within 1e-6.
"""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

DATA = Path(__file__).parent / "data" / "navsim"
#: expected key -> (our metric key, tolerance), per version
KEYS: dict[str, dict[str, tuple[str, float]]] = {
    "v1_1": {
        "nc": ("nc", 0.0),
        "dac": ("dac", 0.0),
        "ttc": ("ttc", 0.0),
        "comfort": ("comfort", 0.0),
        "ep": ("ep", 1e-6),
        "pdms": ("pdms", 1e-6),
    },
    "v2": {
        "nc": ("nc_epdms", 0.0),
        "dac": ("dac", 0.0),
        "ddc": ("ddc", 0.0),
        "tlc": ("tlc", 0.0),
        "ttc": ("ttc_epdms", 0.0),
        "lk": ("lk", 0.0),
        "hc": ("hc", 0.0),
        "ep": ("ep_epdms", 1e-6),
        "epdms_human_filter_ec_dropped": ("epdms", 1e-6),
    },
}
#: the share of plans that must agree, per key
MIN_AGREEMENT = 0.995


def expected() -> dict:
    with gzip.open(DATA / "expected.json.gz", "rt") as f:
        return json.load(f)


def plans_of(rec: dict) -> np.ndarray:
    return np.array([p["poses"] for p in rec["plans"]], dtype=np.float64)


def agreement(version: str, records: list[dict], results: list[dict[str, np.ndarray]]) -> dict[str, tuple[int, int, list]]:
    """Per expected key: (plans that agree, plans, the first few that do not) for our ``results`` (one mapping
    per record, arrays over its plans)."""
    out = {}
    for key, (ours, tol) in KEYS[version].items():
        ok, n, misses = 0, 0, []
        for rec, res in zip(records, results, strict=True):
            for g, plan in enumerate(rec["plans"]):
                want, got = float(plan[version][key]), float(res[ours][g])
                n += 1
                if abs(got - want) <= tol:
                    ok += 1
                elif len(misses) < 5:
                    misses.append((rec["token"], plan["name"], got, want))
        out[key] = (ok, n, misses)
    return out
