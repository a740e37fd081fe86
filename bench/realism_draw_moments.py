"""How much of the seed-to-seed spread of a plant's realism ratios its per-run draw of drivers explains:
for every seed of `cosim sumo-realism --json` reports of a plant that draws its drivers per run, the draw
that run drove (draw seed 1000 + seed, the scenario's number of types, from its population), the draw's
mean log-parameters, and per statistic the share of the ratios' variance over the seeds a least-squares
line in those means explains (R^2), the correlation with each, and how far the draws' means wander (their
std over the seeds against the population's log-std / sqrt(types)).

    PYTHONPATH=. python bench/realism_draw_moments.py [FILE.json ...] [--json]

Default files: bench/results/realism-sumo-ngsim-idm-hier-seeds*.json (the default plant, 120 seeds). The
files must be reports of one plant; the draw is the one their plant configuration records.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from calibration.cf_fit import sample_population
from cosim.sumo.config import DriverDraw

from bench.realism_seed_sets import DEFAULT_GLOB, RESULTS, pooled_rows, read_reports, reported

PROG = "bench/realism_draw_moments.py"
STATS = ("speed_std_kmh", "slow_share", "period_s", "wave_speed_kmh", "acc_std_m_s2", "decel_gt2_share")


def report_draw(reports: list[dict], paths: list[Path]) -> DriverDraw:
    """The per-run draw the reports' plant configuration records (the same in every file of ``paths``)."""
    draws = [rep.get("plant", {}).get("driver_draw") for rep in reports]
    if draws[0] is None:
        raise ValueError(f"{paths[0]}: its plant's drivers are not drawn per run (no driver_draw)")
    if any(d != draws[0] for d in draws[1:]):
        raise ValueError("the files' plants draw their drivers differently; give one plant's reports")
    return DriverDraw(**draws[0])


def draw_means(draw, seed: int) -> np.ndarray:
    """The mean log-parameters (population order) of the drivers the run with seed ``seed`` drew."""
    pop = draw.population
    rows = sample_population(pop, draw.types, draw.draw_seed(seed))
    shift = pop.get("log_shift", {})
    return np.array([np.mean([math.log(r[p] + shift.get(p, 0.0)) for r in rows]) for p in pop["parameters"]])


def explained(x: np.ndarray, y: np.ndarray) -> float:
    """R^2 of the least-squares line of y on the columns of x (with an intercept)."""
    a = np.column_stack([np.ones(len(y)), x])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    ss = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - a @ coef) ** 2).sum()) / ss if ss > 0 else math.nan


def draw_moments(draw, rows: list[dict]) -> dict:
    """The report: the draws' spread and, per statistic, R^2 and the correlations over ``rows``."""
    names = list(draw.population["parameters"])
    x = np.array([draw_means(draw, r["seed"]) for r in rows])
    pop_sd = np.sqrt(np.diag(np.array(draw.population["log_cov"], dtype=float)))
    out = {"types": draw.types, "seeds": len(rows), "parameters": names,
           "draw_mean_log_std": dict(zip(names, x.std(axis=0, ddof=1).tolist())),
           "expected_log_std": dict(zip(names, (pop_sd / math.sqrt(draw.types)).tolist())), "statistics": {}}
    for k in STATS:
        y = np.array([r["ratios"].get(k) for r in rows], dtype=float)
        ok = np.isfinite(y)
        if ok.sum() < len(names) + 3:
            continue
        corr = {n: float(np.corrcoef(x[ok, j], y[ok])[0, 1]) for j, n in enumerate(names)}
        out["statistics"][k] = {"seeds": int(ok.sum()), "ratio_std": float(y[ok].std(ddof=1)),
                                "r2": explained(x[ok], y[ok]), "correlation": corr}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", type=Path, help=f"realism reports (default: bench/results/{DEFAULT_GLOB})")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    files = a.files or sorted(RESULTS.glob(DEFAULT_GLOB))

    def build() -> dict:
        reports = read_reports(files)
        name, rows = pooled_rows(reports)
        return {"scenario": name, "files": [f.name for f in files], **draw_moments(report_draw(reports, files), rows)}

    rep = reported(PROG, build, a.json)
    if isinstance(rep, int):
        return rep
    name = rep["scenario"]
    print(f"{name}: {rep['seeds']} seeds, each with its own draw of {rep['types']} driver types")
    for n in rep["parameters"]:
        print(f"  mean log {n:8s} over the draws: std {rep['draw_mean_log_std'][n]:.4f} "
              f"(population log-std / sqrt(types) {rep['expected_log_std'][n]:.4f})")
    for k, s in rep["statistics"].items():
        corr = ", ".join(f"{n} {c:+.2f}" for n, c in s["correlation"].items())
        print(f"  {k:18s} ratio std {s['ratio_std']:.3f}, explained by the draw's means R^2 {s['r2']:.2f} ({corr})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
