"""Time headways per lane, lane changes and the correlation of the lanes' cell flows, from trajectory
samples (vehicle id, time s, position m, lane label) on a realism window (``cosim.sumo.realism``): why
SUMO's cell flows spread less than I-80's (docs/sumo.md, "Realism").

A vehicle's crossing time of x0 is interpolated linearly between its two samples around x0; a lane's
headways are the differences of the sorted crossing times of the vehicles that are on that lane just after
crossing. Lane changes are a vehicle's lane label differing between two consecutive samples inside the
window, per vehicle-km travelled inside it. ``headway_summary`` gathers them with the per-lane and pooled
cell-flow cv (``realism_stats``'s ``fd_flow_cv``); ``bench/realism_headways.py`` prints it for I-80 and a
SUMO scenario.
"""

from __future__ import annotations

import numpy as np

from calibration.edie import edie_fields

from .realism import RealismWindow, realism_stats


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
    inside = window.contains(x, t)
    pair = (vid[1:] == vid[:-1]) & inside[1:] & inside[:-1]
    km = float(np.sum((x[1:] - x[:-1])[pair])) / 1000.0
    return int(np.count_nonzero(pair & (lane[1:] != lane[:-1]))) / km if km > 0 else float("nan")


def headway_summary(vid, t, x, lane, window: RealismWindow) -> dict:
    """Headways per lane at the window's middle, per-lane and pooled cell-flow cv, the lanes' flow
    correlation and lane changes per vehicle-km, of one set of trajectory samples."""
    x0 = 0.5 * (window.x0 + window.x1)
    hw = lane_headways(vid, t, x, lane, x0, window.t0, window.t1)
    return {"x0_m": x0, "lanes": hw, "median_cv": float(np.median([v["cv"] for v in hw.values()])),
            "per_lane_cell_flow_cv": per_lane_flow_cv(vid, t, x, lane, window),
            "pooled_cell_flow_cv": realism_stats(vid, t, x, lane, window)["fd_flow_cv"],
            "lane_flow_correlation": lane_flow_correlation(vid, t, x, lane, window),
            "lane_changes_per_veh_km": lane_changes_per_km(vid, t, x, lane, window)}
