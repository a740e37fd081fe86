"""What the speed std downstream of the speed-limit zones is made of (docs/results.md, "Speed limits along
the segment"): the spread of the mean speed along the stretch (vehicles speeding up out of a zone) against
the speeds' variation in time at each place.

    PYTHONPATH=. python bench/downstream_speeds.py OUT --from-m 750 [--controllers open-loop,cascade-backstepping] [--json]

OUT: a folder of ``cosim sumo-compare`` runs (OUT/runs/<controller>_seed<seed>/sumo_result.npz). On the
fine speed field of each run (the one the run's figures use), over the cells with centre x >= --from-m:
``total_std`` the std over every cell and time (the paired table's downstream speed std), ``profile_std``
the std along x of each cell's time-mean speed, ``temporal_std`` the mean over the cells of each cell's std
in time, ``profile_kmh`` the time-mean speed of the stretch's first and last cell, and ``thirds_kmh`` the
stretch's mean speed and speed std over the first and the last third of the run (km/h: how much of the
total is the stretch changing state during the run); means over the seeds.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from cosim.loop import Result


def stretch_figures(v: np.ndarray, x: np.ndarray, x_from: float) -> dict:
    """The figures of one speed field v[t, x] (m/s) over the cells with centre >= x_from (m)."""
    d = np.asarray(v, dtype=float)[:, np.asarray(x) >= x_from]
    if d.shape[1] == 0:
        raise ValueError(f"--from-m {x_from:g}: no cell centre at or beyond it (the last is at {float(x[-1]):g} m)")
    mean_x = np.nanmean(d, axis=0)
    third = d.shape[0] // 3
    parts = (d[:third], d[d.shape[0] - third:])
    return {"total_std": float(np.nanstd(d)), "profile_std": float(np.nanstd(mean_x)),
            "temporal_std": float(np.nanmean(np.nanstd(d, axis=0))),
            "profile_kmh": [float(mean_x[0] * 3.6), float(mean_x[-1] * 3.6)],
            "thirds_kmh": {"mean": [float(np.nanmean(p) * 3.6) for p in parts],
                           "std": [float(np.nanstd(p) * 3.6) for p in parts]}}


def controller_figures(out: Path, name: str, x_from: float) -> dict | None:
    rows = []
    for d in sorted((out / "runs").glob(f"{name}_seed*")):
        if (d / "sumo_result.npz").is_file():
            r = Result.load(d / "sumo_result")
            rows.append(stretch_figures(r.extras.get("v_fine", r.v), r.x, x_from))
    if not rows:
        return None
    out_ = {k: float(np.mean([r[k] for r in rows])) for k in ("total_std", "profile_std", "temporal_std")}
    out_["profile_kmh"] = [float(np.mean([r["profile_kmh"][i] for r in rows])) for i in (0, 1)]
    out_["thirds_kmh"] = {k: [float(np.mean([r["thirds_kmh"][k][i] for r in rows])) for i in (0, 1)]
                          for k in ("mean", "std")}
    out_["seeds"] = len(rows)
    return out_


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--from-m", type=float, required=True, help="start of the stretch (m from the segment's start)")
    ap.add_argument("--controllers", default="open-loop,cascade-backstepping")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rep = {}
    try:
        for name in a.controllers.split(","):
            f = controller_figures(a.out, name, a.from_m)
            if f is None:
                print(f"{a.out}: no finished run of {name} in {a.out / 'runs'}", file=sys.stderr)
                return 2
            rep[name] = f
    except ValueError as e:
        print(e, file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(rep, indent=1))
        return 0
    for name, f in rep.items():
        print(f"{name} ({f['seeds']} seeds): total std {f['total_std'] * 3.6:.2f} km/h; along x (the time-mean "
              f"profile) {f['profile_std'] * 3.6:.2f} km/h, mean speed {f['profile_kmh'][0]:.0f} -> "
              f"{f['profile_kmh'][1]:.0f} km/h; in time {f['temporal_std'] * 3.6:.2f} km/h per cell; first / last "
              f"third of the run: mean {f['thirds_kmh']['mean'][0]:.1f} / {f['thirds_kmh']['mean'][1]:.1f} km/h, std "
              f"{f['thirds_kmh']['std'][0]:.2f} / {f['thirds_kmh']['std'][1]:.2f} km/h")
    return 0


if __name__ == "__main__":
    sys.exit(main())
