"""Where a plant's accelerations differ from I-80's: the acceleration spread and the share of
decelerations harder than 2 m/s^2 by speed band (``cosim.sumo.realism.speed_bands``), I-80
against SUMO scenarios' open loops on the realism windows (docs/results.md, "Do the SUMO drivers behave
like real ones?").

    PYTHONPATH=. python bench/realism_accel_bands.py [--scenario sumo-ngsim-idm ...] [--seeds 0-4] [--json]

Per scenario and band: the samples pooled over the seeds and the three windows. Each seed runs in its
own process (libsumo), one after the other.
"""

from __future__ import annotations

import argparse

import numpy as np

from cosim.study.seed_sets import parse_seeds
from cosim.sumo.realism import I80_WINDOW, SUMO_DURATION, _read_i80, accelerations_with_speed, speed_bands, spot_windows
from cosim.sumo.runner import run_sumo_isolated
from cosim.sumo.scenarios import load_sumo_scenario, scenario_name
from models.control import ConstantOutflow
from models.jsonio import dumps


def _codes(vid) -> np.ndarray:
    return np.unique(np.asarray(vid), return_inverse=True)[1]


def i80_bands() -> list[dict]:
    _, tr = _read_i80(None)
    inside = I80_WINDOW.contains(tr.x, tr.t)
    return speed_bands(*accelerations_with_speed(_codes(tr.vehicle_id), tr.t, tr.v, inside))


def scenario_bands(scenario: str, seeds: list[int]) -> list[dict]:
    cfg = load_sumo_scenario(scenario)
    L = cfg.network.segment_length
    acc, speed = [], []
    for seed in seeds:
        out = run_sumo_isolated(cfg, ConstantOutflow(cfg.q_warmup), T=SUMO_DURATION, dt=20.0, seed=seed,
                                keep_trajectories=True)
        tj = out.extras["trajectories"]
        keep = tj["lane"] >= 0
        vid, t, x, v = (np.asarray(tj[k][keep]) for k in ("vehicle_id", "t", "x", "v"))
        vid = _codes(vid)
        for w in spot_windows(L, SUMO_DURATION):
            inside = w.contains(x, t)
            a, s = accelerations_with_speed(vid, t, v, inside)
            acc.append(a)
            speed.append(s)
    return speed_bands(np.concatenate(acc), np.concatenate(speed))


def _table(name: str, bands: list[dict]) -> str:
    lines = [name]
    for b in bands:
        hi = "inf" if b["v_hi_m_s"] is None else f"{b['v_hi_m_s']:g}"
        lines.append(f"  {b['v_lo_m_s']:g}-{hi} m/s: share {b['share']:.3f}, acceleration std {b['acc_std_m_s2']:.3f} "
                     f"m/s^2, decelerating harder than 2 m/s^2 {100 * b['decel_gt2_share']:.3f} %")
    return "\n".join(lines)


def bands_main(prog: str, doc: str, i80, per_scenario, table, argv=None) -> int:
    """The command of a band script: I-80's bands (``i80()``) and each --scenario's over --seeds
    (``per_scenario(scenario, seeds)``), printed by ``table(name, bands)`` or as one JSON object."""
    ap = argparse.ArgumentParser(prog=prog, description=doc.split("\n\n")[0])
    ap.add_argument("--scenario", action="append", help="SUMO scenario (repeatable; default sumo-ngsim-idm)")
    ap.add_argument("--seeds", default="0-4", help="seeds A-B (default 0-4, development seeds)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    seeds = parse_seeds(a.seeds)
    rep = {"seeds": seeds, "i80": i80(), "scenarios": {}}
    for sc in a.scenario or ["sumo-ngsim-idm"]:
        rep["scenarios"][scenario_name(sc)] = per_scenario(sc, seeds)
    if a.json:
        print(dumps(rep))
        return 0
    print(table("I-80", rep["i80"]))
    for name, bands in rep["scenarios"].items():
        print(table(f"{name}, seeds {a.seeds}", bands))
    return 0


def main(argv=None) -> int:
    return bands_main("bench/realism_accel_bands.py", __doc__, i80_bands, scenario_bands, _table, argv)


if __name__ == "__main__":
    raise SystemExit(main())
