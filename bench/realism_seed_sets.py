"""How often a 20-seed median meets every realism target: the seeds of several `cosim sumo-realism --json`
reports of one plant pooled, the targets checked on random sets of 20 of them as `cosim sumo-realism`
checks its own seeds (the median ratios, SUMO's pooled event rates), and per target the pooled median
and how often the sets miss it.

    PYTHONPATH=. python bench/realism_seed_sets.py [FILE.json ...] [--size 20] [--draws 4000] [--seed 0] [--json]

Default files: bench/results/realism-sumo-ngsim-idm-hier-seeds*.json (the default plant, 120 seeds). The
files must be reports of one scenario; a seed in several files counts once. The sets are drawn without
replacement from the pooled seeds, seeded (--seed).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from cosim.sumo.realism import TARGETS, check_targets, median_ratios, seed_summary
from models.jsonio import dumps

PROG = "bench/realism_seed_sets.py"
RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_GLOB = "realism-sumo-ngsim-idm-hier-seeds*.json"


def read_reports(paths: list[Path]) -> list[dict]:
    """The `cosim sumo-realism --json` reports in ``paths`` (each checked to be one)."""
    reports = []
    for p in paths:
        if not p.is_file():
            raise ValueError(f"{p}: no such file")
        rep = json.loads(p.read_text())
        if "per_seed" not in rep:
            raise ValueError(f"{p}: not a `cosim sumo-realism --json` report (no 'per_seed')")
        reports.append(rep)
    return reports


def pooled_rows(reports: list[dict]) -> tuple[str, list[dict]]:
    """The scenario and its per-seed rows over the reports (sorted by seed, each seed once)."""
    names, rows = set(), {}
    for rep in reports:
        names.add(rep["scenario"])
        rows.update({r["seed"]: r for r in rep["per_seed"]})
    if len(names) != 1:
        raise ValueError(f"the files hold reports of {len(names)} scenarios ({', '.join(sorted(names))}); give one plant's")
    return names.pop(), [rows[s] for s in sorted(rows)]


def reported(prog: str, build, as_json: bool) -> dict | int:
    """``build()``'s report for the caller to print as text, or the exit status once it is done with: 2
    after one line on stderr naming the bad input, 0 after printing the report as one JSON object."""
    try:
        rep = build()
    except (ValueError, KeyError, json.JSONDecodeError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    if as_json:
        print(dumps(rep))
        return 0
    return rep


def set_targets(rows: list[dict]) -> dict:
    """`check_targets` on the median ratios and the pooled SUMO statistics of these seeds."""
    return check_targets(median_ratios([r["ratios"] for r in rows]), seed_summary([r["sumo"] for r in rows]))


def seed_sets(rows: list[dict], size: int = 20, draws: int = 4000, seed: int = 0) -> dict:
    """The share of ``draws`` random sets of ``size`` seeds meeting every target, and per target the
    share missing it; the targets on all the pooled seeds."""
    if not 2 <= size <= len(rows):
        raise ValueError(f"--size {size}: between 2 and the {len(rows)} pooled seeds")
    rng = np.random.default_rng(seed)
    missed = dict.fromkeys(TARGETS, 0)
    passed = 0
    for _ in range(draws):
        idx = rng.choice(len(rows), size, replace=False)
        t = set_targets([rows[i] for i in idx])
        passed += t["all_within_targets"]
        for k, v in t["targets"].items():
            missed[k] += not v["pass"]
    pooled = set_targets(rows)
    return {"seeds": len(rows), "size": size, "draws": draws, "seed": seed, "share_all_within_targets": passed / draws,
            "share_missed": {k: n / draws for k, n in missed.items() if n},
            "pooled": {k: {"value": v["value"], "range": v["range"], "pass": v["pass"]}
                       for k, v in pooled["targets"].items()},
            "pooled_all_within_targets": pooled["all_within_targets"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", type=Path, help=f"realism reports (default: bench/results/{DEFAULT_GLOB})")
    ap.add_argument("--size", type=int, default=20, help="seeds per set (default 20, as cosim sumo-realism)")
    ap.add_argument("--draws", type=int, default=4000, help="random sets (default 4000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the draws")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    files = a.files or sorted(RESULTS.glob(DEFAULT_GLOB))

    def build() -> dict:
        if a.draws < 1:
            raise ValueError(f"--draws {a.draws}: at least 1")
        name, rows = pooled_rows(read_reports(files))
        return {"scenario": name, "files": [f.name for f in files], **seed_sets(rows, a.size, a.draws, a.seed)}

    rep = reported(PROG, build, a.json)
    if isinstance(rep, int):
        return rep
    name = rep["scenario"]
    print(f"{name}: {rep['seeds']} seeds pooled from {len(files)} files; {a.draws} random sets of {a.size}")
    print(f"sets meeting every target: {rep['share_all_within_targets']:.1%}")
    for k, v in rep["pooled"].items():
        miss = rep["share_missed"].get(k, 0.0)
        val = "-" if v["value"] is None or not math.isfinite(v["value"]) else f"{v['value']:.3f}"
        print(f"  {k:34s} pooled {val:>7s}  band [{v['range'][0]:g}, {v['range'][1]:g}]  sets missing it {miss:.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
