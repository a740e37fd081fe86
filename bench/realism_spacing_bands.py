"""Where a plant's queue is denser than I-80's: the spacings of followers to their leaders by the
follower's speed (``cosim.sumo.realism.spacing_bands``: 15th percentile, median, mean, 85th percentile),
I-80 against SUMO scenarios' open loops on the realism windows (docs/results.md, "Why the queue is
denser").

    PYTHONPATH=. python bench/realism_spacing_bands.py [--scenario sumo-ngsim-idm ...] [--seeds 0-4] [--json]

Per scenario and band: the samples pooled over the seeds and the three windows. Each seed runs in its
own process (libsumo), one after the other, with the scenario's drivers as the scenario draws them.
"""

from __future__ import annotations

import argparse

import numpy as np

from bench.realism_accel_bands import _codes, _seeds
from cosim.sumo.realism import I80_WINDOW, SUMO_DURATION, _read_i80, spacing_bands, spot_windows
from cosim.sumo.runner import run_sumo_isolated
from cosim.sumo.scenarios import load_sumo_scenario, scenario_name
from models.control import ConstantOutflow
from models.jsonio import dumps


def i80_bands() -> list[dict]:
    _, tr = _read_i80(None)
    return spacing_bands(tr.t, tr.x, tr.v, tr.lane, I80_WINDOW.contains(tr.x, tr.t))


def scenario_bands(scenario: str, seeds: list[int]) -> list[dict]:
    cfg = load_sumo_scenario(scenario)
    L = cfg.network.segment_length
    rows = []
    for seed in seeds:
        out = run_sumo_isolated(cfg, ConstantOutflow(cfg.q_warmup), T=SUMO_DURATION, dt=20.0, seed=seed,
                                keep_trajectories=True)
        tj = out.extras["trajectories"]
        keep = tj["lane"] >= 0
        vid, t, x, v, lane = (np.asarray(tj[k][keep]) for k in ("vehicle_id", "t", "x", "v", "lane"))
        vid = _codes(vid)
        for w in spot_windows(L, SUMO_DURATION):
            rows.append((t, x, v, lane + 1000 * len(rows), w.contains(x, t)))  # each window its own lanes
    t, x, v, lane, inside = (np.concatenate([r[k] for r in rows]) for k in range(5))
    # every (seed, window) is a copy of its run whose lane labels are its own, so that a leader is
    # searched for in the follower's own run only (anywhere ahead, as on I-80)
    return spacing_bands(t, x, v, lane, inside)


def _table(name: str, bands: list[dict]) -> str:
    lines = [name]
    for b in bands:
        lines.append(f"  {b['v_lo_m_s']:g}-{b['v_hi_m_s']:g} m/s: {b['samples']:7d} samples, spacing p15 {b['p15_m']:5.1f}, "
                     f"median {b['median_m']:5.1f}, mean {b['mean_m']:5.1f}, p85 {b['p85_m']:5.1f} m")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/realism_spacing_bands.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", action="append", help="SUMO scenario (repeatable; default sumo-ngsim-idm)")
    ap.add_argument("--seeds", default="0-4", help="seeds A-B (default 0-4, development seeds)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    seeds = _seeds(a.seeds)
    rep = {"seeds": seeds, "i80": i80_bands(), "scenarios": {}}
    for sc in a.scenario or ["sumo-ngsim-idm"]:
        rep["scenarios"][scenario_name(sc)] = scenario_bands(sc, seeds)
    if a.json:
        print(dumps(rep))
        return 0
    print(_table("I-80", rep["i80"]))
    for name, bands in rep["scenarios"].items():
        print(_table(f"{name}, seeds {a.seeds}", bands))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
