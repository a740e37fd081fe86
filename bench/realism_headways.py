"""Time headways per lane at the middle of the realism window and lane changes per vehicle-km, I-80
against a SUMO scenario's open loop (docs/sumo.md, "The search", fourth search: why SUMO's cell flows
spread less than I-80's).

    PYTHONPATH=. .venv/bin/python bench/realism_headways.py [--scenario sumo-ngsim] [--seed 0] [--json]
    PYTHONPATH=. .venv/bin/python bench/realism_headways.py --candidate CANDIDATES.json --name NAME   # a search candidate

A vehicle's crossing time of x0 is interpolated linearly between its two samples around x0; a lane's
headways are the differences of the sorted crossing times of the vehicles that are on that lane just after
crossing. Printed per lane: mean headway (s), coefficient of variation, number of headways; and the
median over lanes of the cell-flow cv of ``realism_stats`` on each lane alone (the statistic
``fd_flow_cv`` without pooling the lanes), the pooled one, and the mean correlation between the lanes'
cell flows; lane changes (a vehicle's lane label differing between two consecutive samples inside the
window) per vehicle-km travelled inside the window.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from calibration.edie import edie_fields
from calibration.readers import read_trajectories
from cosim.sumo.realism import I80_FILE, I80_WINDOW, SUMO_DURATION, RealismWindow, realism_stats, spot_windows
from cosim.sumo.runner import run_sumo
from cosim.sumo.scenarios import load_sumo_scenario
from models.control import ConstantOutflow


def lane_headways(vid, t, x, lane, x0: float, t0: float, t1: float) -> dict[int, dict]:
    """{lane: {mean_s, cv, n}} of the time headways at x0 within [t0, t1] (lanes with more than 20)."""
    order = np.lexsort((t, vid))
    vid, t, x, lane = vid[order], t[order], x[order], lane[order]
    i = np.nonzero((vid[1:] == vid[:-1]) & (x[:-1] < x0) & (x[1:] >= x0))[0]
    tc = t[i] + (x0 - x[i]) / (x[i + 1] - x[i]) * (t[i + 1] - t[i])
    on = lane[i + 1]
    out = {}
    for ln in np.unique(on):
        h = np.diff(np.sort(tc[(on == ln) & (tc >= t0) & (tc <= t1)]))
        if h.size > 20:
            out[int(ln)] = {"mean_s": float(h.mean()), "cv": float(h.std() / h.mean()), "n": int(h.size)}
    return out


def per_lane_flow_cv(vid, t, x, lane, window: RealismWindow) -> float:
    """Median over lanes of the cell-flow cv of each lane alone."""
    cvs = [realism_stats(vid[lane == ln], t[lane == ln], x[lane == ln], lane[lane == ln], window)["fd_flow_cv"]
           for ln in np.unique(lane)]
    return float(np.median(cvs))


def lane_flow_correlation(vid, t, x, lane, window: RealismWindow) -> float:
    """Mean over pairs of lanes of the correlation of their cell flows (the same Edie cells): 1 when the
    lanes' flows rise and fall together, 0 when independent, below 0 when one lane's loss is another's gain."""
    q = [edie_fields(vid[lane == ln], t[lane == ln], x[lane == ln], window.x_edges, window.t_edges).flow.ravel()
         for ln in np.unique(lane)]
    return float(np.mean([np.corrcoef(q[i], q[j])[0, 1] for i in range(len(q)) for j in range(i + 1, len(q))]))


def lane_changes_per_km(vid, t, x, lane, window: RealismWindow) -> float:
    """Lane changes per vehicle-km driven inside the window's x range and time span."""
    order = np.lexsort((t, vid))
    vid, t, x, lane = vid[order], t[order], x[order], lane[order]
    inside = (x >= window.x0) & (x < window.x1) & (t >= window.t0) & (t <= window.t1)
    pair = (vid[1:] == vid[:-1]) & inside[1:] & inside[:-1]
    km = float(np.sum((x[1:] - x[:-1])[pair])) / 1000.0
    return int(np.count_nonzero(pair & (lane[1:] != lane[:-1]))) / km if km > 0 else float("nan")


def summary(vid, t, x, lane, window: RealismWindow) -> dict:
    x0 = 0.5 * (window.x0 + window.x1)
    hw = lane_headways(vid, t, x, lane, x0, window.t0, window.t1)
    return {"x0_m": x0, "lanes": hw, "median_cv": float(np.median([v["cv"] for v in hw.values()])),
            "per_lane_cell_flow_cv": per_lane_flow_cv(vid, t, x, lane, window),
            "pooled_cell_flow_cv": realism_stats(vid, t, x, lane, window)["fd_flow_cv"],
            "lane_flow_correlation": lane_flow_correlation(vid, t, x, lane, window),
            "lane_changes_per_veh_km": lane_changes_per_km(vid, t, x, lane, window)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/realism_headways.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="sumo-ngsim")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--candidate", help="a candidates file of bench/realism_search.py (with --name)")
    ap.add_argument("--name", help="the candidate's name in --candidate")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if (a.candidate is None) != (a.name is None):
        ap.error("--candidate and --name go together")
    tr = read_trajectories(Path(__file__).resolve().parents[1] / I80_FILE, lanes="1-6")
    real = summary(np.asarray(tr.vehicle_id), np.asarray(tr.t, float), np.asarray(tr.x, float), np.asarray(tr.lane),
                   I80_WINDOW)
    if a.candidate:
        from bench.realism_search import build  # lazy: the search script, only for a candidate  # noqa: PLC0415

        match = [c for c in json.loads(Path(a.candidate).read_text()) if c["name"] == a.name]
        if not match:
            ap.error(f"--name: no candidate {a.name!r} in {a.candidate}")
        cfg, label = build(match[0], match[0].get("base", "sumo-strong-waves")), a.name
    else:
        cfg, label = load_sumo_scenario(a.scenario), a.scenario
    out = run_sumo(cfg, ConstantOutflow(cfg.q_warmup), T=SUMO_DURATION, dt=20.0, seed=a.seed, keep_trajectories=True)
    tj = out.extras["trajectories"]
    keep = tj["lane"] >= 0
    L = cfg.network.segment_length
    w = spot_windows(L, SUMO_DURATION, spots=(0.5,))[0]  # the middle one of the realism windows
    sim = summary(*(np.asarray(tj[k][keep]) for k in ("vehicle_id", "t", "x", "lane")), w)
    rep = {"i80": real, label: sim, "seed": a.seed}
    print(json.dumps(rep, indent=None if a.json else 1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
