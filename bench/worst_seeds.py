"""Where a controller makes a seed worse than the fixed-rate meter (docs/results.md, "Does the inlet speed
limit add to it?"): the worse seeds, where on the segment it happens, and which of the run's figures go
with it across the seeds.

    PYTHONPATH=. python bench/worst_seeds.py OUT --controller two-sided-backstepping [--json]

OUT: a folder of ``cosim sumo-compare`` runs (OUT/runs/<controller>_seed<seed>/case.json); every seed with
the controller's and the fixed-rate meter's (``open-loop``) case is used. For each of the waves per cell
and the time below 20 km/h: the relative change per seed (the paired table's d_s), the seeds made worse
with the change on the inlet stretch and downstream of it (the case's ``inlet_`` and ``downstream_``
figures), the means over the seeds of the whole segment's, the inlet stretch's and the downstream
stretch's figure for both, and the Pearson correlation of the change across the seeds with figures of the
controller's run (its ramp flow, ramp queue, throughput) and of the fixed rate's (the seed's own level).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cosim.study.paired import pct_differences_by_seed

BASELINE = "open-loop"
METRICS = ("waves_per_cell", "slow_share")
COVARIATES = ("ramp_flow_veh_h", "ramp_queue_mean", "throughput_veh_h")  # of the controller's run


def case_rows(out: Path, names: list[str]) -> list[dict]:
    """The finished cases (OUT/runs/<name>_seed<seed>/case.json) of the named controllers, each with its
    controller and seed."""
    rows = []
    for n in names:
        for p in sorted((out / "runs").glob(f"{n}_seed*/case.json")):
            rows.append({**json.loads(p.read_text()), "controller": n,
                         "seed": int(p.parent.name.rsplit("_seed", 1)[1])})
    return rows


def pairs(out: Path, name: str) -> list[tuple[int, dict, dict]]:
    """(seed, fixed-rate case, controller case) of every seed with both finished."""
    cases = {(r["controller"], r["seed"]): r for r in case_rows(out, [BASELINE, name])}
    return [(s, cases[(BASELINE, s)], c) for (n, s), c in sorted(cases.items(), key=lambda kv: kv[0][1])
            if n == name and (BASELINE, s) in cases]


def correlation(a, b) -> float | None:
    """Pearson correlation over the pairs where both are finite (None: fewer than 3, or one constant)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
        return None
    return float(np.corrcoef(a[ok], b[ok])[0, 1])


def report(rows: list[tuple[int, dict, dict]]) -> dict:
    out = {"seeds": len(rows)}
    for m in METRICS:
        by_seed = pct_differences_by_seed({s: c[m] for s, _, c in rows}, {s: b[m] for s, b, _ in rows})
        rel = [by_seed.get(s, float("nan")) for s, _, _ in rows]  # the paired table's d_s (NaN: no finite base)
        worse = [{"seed": s, "change_pct": r, "fixed_rate": b[m], "controller": c[m],
                  "inlet": [b.get(f"inlet_{m}"), c.get(f"inlet_{m}")],
                  "downstream": [b.get(f"downstream_{m}"), c.get(f"downstream_{m}")]}
                 for (s, b, c), r in zip(rows, rel) if r > 0]
        corr = {f"controller {k}": correlation(rel, [c.get(k) for _, _, c in rows]) for k in COVARIATES}
        corr[f"fixed rate {m}"] = correlation(rel, [b[m] for _, b, _ in rows])
        means = {f"{part}{m}": [_mean([b.get(f"{part}{m}") for _, b, _ in rows]),
                                  _mean([c.get(f"{part}{m}") for _, _, c in rows])] for part in ("", "inlet_", "downstream_")}
        out[m] = {"mean_change_pct": float(np.nanmean(rel)), "worse": sorted(worse, key=lambda w: -w["change_pct"]),
                  "correlation_with_change": corr, "means_fixed_rate_controller": means}
    return out


def _mean(vals) -> float | None:
    v = [float(x) for x in vals if isinstance(x, (int, float))]
    return float(np.mean(v)) if v else None


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.3g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--controller", required=True)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = pairs(a.out, a.controller)
    if not rows:
        print(f"{a.out}: no seed with both {BASELINE} and {a.controller} finished in {a.out / 'runs'}", file=sys.stderr)
        return 2
    rep = report(rows)
    if a.json:
        print(json.dumps(rep, indent=1))
        return 0
    for m in METRICS:
        r = rep[m]
        print(f"{m}: mean change {r['mean_change_pct']:+.1f} % over {rep['seeds']} seeds, {len(r['worse'])} worse")
        for w in r["worse"]:
            print(f"  seed {w['seed']}: {w['change_pct']:+.1f} % ({_fmt(w['fixed_rate'])} -> {_fmt(w['controller'])}); "
                  f"inlet {_fmt(w['inlet'][0])} -> {_fmt(w['inlet'][1])}, downstream {_fmt(w['downstream'][0])} -> "
                  f"{_fmt(w['downstream'][1])}")
        print("  means, fixed rate -> controller: " + ", ".join(
            f"{k} {_fmt(a)} -> {_fmt(b)}" for k, (a, b) in r["means_fixed_rate_controller"].items()))
        print("  correlation with the change: " + ", ".join(f"{k} {_fmt(v)}" for k, v in r["correlation_with_change"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
