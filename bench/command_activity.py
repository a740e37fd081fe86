"""What the meter's controllers do on each seed, against what they change (docs/results.md, "Where a law
makes things worse").

    PYTHONPATH=. python bench/command_activity.py OUT [OUT ...] [--controllers backstepping,alinea] [--json]

OUT: folders of ``cosim sumo-compare`` runs (OUT/runs/<controller>_seed<seed>/sumo_result.npz); every seed
with the controller's and the fixed-rate meter's (``open-loop``) runs is used. Per seed: the command's mean
offset from the fixed rate and its standard deviation (veh/s), and the change of the time below 20 km/h
(share of the finite cells of the recorded fine speed field, as in the run's summary) and of the speed std (km/h, over the cells and
periods) against the fixed rate. Per controller: their means, the correlations of the changes with the
command's activity and with the fixed rate's own slow share, and the worst seed.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from bench.worst_seeds import correlation
from cosim.loop import Result

SLOW_KMH = 20.0


def seed_rows(outs: list[Path], name: str, baselines: dict | None = None) -> list[dict]:
    """The per-seed rows of one controller; baselines: the fixed rate's (command mean, speeds) by run
    folder, filled and reused across controllers (each baseline run is read once)."""
    baselines = {} if baselines is None else baselines
    rows = []
    for out in outs:
        for d in sorted((out / "runs").glob(f"{name}_seed*")):
            seed = int(d.name.rsplit("_seed", 1)[1])
            base = out / "runs" / f"open-loop_seed{seed}" / "sumo_result"
            if not (d / "sumo_result.npz").is_file() or not base.with_suffix(".npz").is_file():
                continue
            if base not in baselines:
                o = Result.load(base)
                baselines[base] = (float(np.mean(o.q_cmd)), _speeds_kmh(o))
            o_cmd, vo = baselines[base]
            r = Result.load(d / "sumo_result")
            vr = _speeds_kmh(r)
            rows.append({"seed": seed, "command_offset": float(np.mean(r.q_cmd)) - o_cmd,
                         "command_std": float(np.std(r.q_cmd)),
                         "slow_change": _slow(vr) - _slow(vo), "fixed_rate_slow": _slow(vo),
                         "speed_std_change_kmh": float(np.nanstd(vr) - np.nanstd(vo))})
    return rows


def _slow(v_kmh: np.ndarray) -> float:
    fin = v_kmh[np.isfinite(v_kmh)]
    return float(np.mean(fin < SLOW_KMH))


def _speeds_kmh(r: Result) -> np.ndarray:
    """The speed field the run's summary figures are computed on (the fine field where it was recorded)."""
    return np.asarray(r.extras.get("v_fine", r.v), dtype=float) * 3.6


def summarize(rows: list[dict]) -> dict:
    col = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    worst = max(rows, key=lambda r: r["slow_change"])
    return {"seeds": len(rows), "command_offset_mean": float(col["command_offset"].mean()),
            "command_std_mean": float(col["command_std"].mean()),
            "slow_change_mean": float(col["slow_change"].mean()),
            "seeds_slower": int(np.sum(col["slow_change"] > 0)),
            "corr_slow_change_command_std": correlation(col["command_std"], col["slow_change"]),
            "corr_slow_change_command_offset": correlation(col["command_offset"], col["slow_change"]),
            "corr_slow_change_fixed_rate_slow": correlation(col["fixed_rate_slow"], col["slow_change"]),
            "worst": worst}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("outs", nargs="+", type=Path)
    p.add_argument("--controllers", default="backstepping,pi,alinea,pi-alinea")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    rep, baselines = {}, {}
    for name in a.controllers.split(","):
        rows = seed_rows(a.outs, name, baselines)
        if rows:
            rep[name] = summarize(rows)
    if a.json:
        print(json.dumps(rep, indent=1))
        return 0
    print("| controller | seeds | command offset (veh/s) | command std (veh/s) | time < 20 km/h change | seeds worse | "
          "corr. with command std | corr. with the fixed rate's slow share | worst seed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n, s in rep.items():
        c = [f"{v:+.2f}" if v is not None else "-" for v in (s["corr_slow_change_command_std"],
                                                               s["corr_slow_change_fixed_rate_slow"])]
        w = s["worst"]
        print(f"| {n} | {s['seeds']} | {s['command_offset_mean']:+.4f} | {s['command_std_mean']:.3f} | "
              f"{100 * s['slow_change_mean']:+.2f} pt | {s['seeds_slower']} | {c[0]} | {c[1]} | "
              f"{w['seed']} ({100 * w['fixed_rate_slow']:.1f} % -> {100 * (w['fixed_rate_slow'] + w['slow_change']):.1f} %) |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
