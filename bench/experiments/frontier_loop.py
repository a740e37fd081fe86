"""What the meter did at each point of a `cosim sumo-frontier` output, from the runs' per-period
records (OUT/<point>/runs/<controller>_seed<s>/sumo_result.npz), pooled over the seeds:
the realized ramp flow per control period (5 / 50 / 95 % quantiles, veh/h), the commanded outflow's
5 / 95 % quantiles (veh/h), the share of periods that ended with a ramp queue of at least 3 vehicles,
and the RMS of achieved minus commanded outflow (veh/h).

    python -m bench.experiments.frontier_loop out/frontier-ngsim
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cosim.loop import Result


def point_stats(point_dir: Path) -> dict:
    out = {}
    by_ctrl: dict[str, list[Path]] = {}
    for case in sorted(point_dir.glob("runs/*_seed*/sumo_result.npz")):
        by_ctrl.setdefault(case.parent.name.rsplit("_seed", 1)[0], []).append(case)
    for name, cases in by_ctrl.items():
        ramp, cmd, err, queue = [], [], [], []
        for c in cases:
            r = Result.load(c.with_suffix(""))  # either file format
            ramp.append(r.extras["ramp_flow"] * 3600.0)
            cmd.append(r.q_cmd * 3600.0)
            err.append((r.q_out - r.q_cmd) * 3600.0)
            queue.append(r.extras["ramp_queue"])
        ramp, cmd, err, queue = (np.concatenate(a) for a in (ramp, cmd, err, queue))
        out[name] = {"seeds": len(cases), "ramp_flow_q05_q50_q95": np.percentile(ramp, [5, 50, 95]).tolist(),
                     "q_cmd_q05_q95": np.percentile(cmd, [5, 95]).tolist(),
                     "queue_ge3_share": float(np.mean(queue >= 3)), "tracking_rms": float(np.sqrt(np.mean(err**2)))}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="the --out folder of a cosim sumo-frontier run")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    root = Path(a.out)
    if not (root / "frontier.json").is_file() and not any(root.glob("*/runs")):
        print(f"{a.out}: not a sumo-frontier output folder (no frontier.json, no */runs)", file=sys.stderr)
        return 2
    rep = {p.name: point_stats(p) for p in sorted(root.iterdir()) if (p / "runs").is_dir()}
    if a.json:
        print(json.dumps(rep, indent=1))
        return 0
    print("| point | controller | seeds | ramp flow per period q05 / q50 / q95 (veh/h) | commanded outflow q05 / q95 (veh/h) "
          "| periods with ramp queue >= 3 | outflow - command RMS (veh/h) |")
    print("|---|---|---|---|---|---|---|")
    for pt, st in rep.items():
        for n, s in st.items():
            r, c = s["ramp_flow_q05_q50_q95"], s["q_cmd_q05_q95"]
            print(f"| {pt} | {n} | {s['seeds']} | {r[0]:.0f} / {r[1]:.0f} / {r[2]:.0f} | {c[0]:.0f} / {c[1]:.0f} "
                  f"| {100 * s['queue_ge3_share']:.0f} % | {s['tracking_rms']:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
