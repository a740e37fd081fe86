"""Where a plant's queue is denser than I-80's: the spacings of followers to their leaders by the
follower's speed (``cosim.sumo.realism.spacing_bands``: 15th percentile, median, mean, 85th percentile),
I-80 against SUMO scenarios' open loops on the realism windows (docs/results.md, "Why the queues
are denser than I-80's").

    PYTHONPATH=. python bench/realism_spacing_bands.py [--scenario sumo-ngsim-idm ...] [--seeds 0-4] [--json]

Per scenario and band: the samples pooled over the seeds and the three windows. Each seed runs in its
own process (libsumo), one after the other, with the scenario's drivers as the scenario draws them.
"""

from __future__ import annotations

import numpy as np

from bench.realism_accel_bands import _codes, bands_main
from cosim.sumo.realism import I80_WINDOW, SUMO_DURATION, _read_i80, spacing_bands, spot_windows
from cosim.sumo.runner import run_sumo_isolated
from cosim.sumo.scenarios import load_sumo_scenario
from models.control import ConstantOutflow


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
    return bands_main("bench/realism_spacing_bands.py", __doc__, i80_bands, scenario_bands, _table, argv)


if __name__ == "__main__":
    raise SystemExit(main())
