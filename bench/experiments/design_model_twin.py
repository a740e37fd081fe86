"""Experiment: what the design model itself predicts for the ramp meter, its limits and its noise.

    PYTHONPATH=. .venv/bin/python bench/experiments/design_model_twin.py [--calibration FILE] [--seeds 1-10] [--json]

The SUMO comparisons find that no outlet law reduces the stop-and-go (docs/sumo.md, the headline and the
frontier maps). This asks the design model the same question, step by step from the paper's setting to
the meter's: the nonlinear ARZ plant of the default scenario's design calibration (sumo-ngsim-4l: rho*
155.7 veh/km, lambda1 7.65, lambda2 4.66 m/s, tau 60 s, L 1000 m, t_F 345 s) on 40 cells of 25 m (the
SUMO sensing cells), from the stop-and-go initial condition (amplitude 0.1, the paper's, and 0.3, about
the SUMO segment's speed std), over 3 t_F (1050 s, the SUMO horizon), exact backstepping against the
constant outflow q* (the fixed-rate meter), each row adding one of the meter's constraints:

1. as derived: no limits, control period 0.9 of the CFL limit, the state seen exactly;
2. + the meter's outflow range [C - r_max, C - r_min] = [3784, 4504] veh/h around q* = 4288 veh/h;
3. + the 30 s control period with Edie averages over the last 30 s (the SUMO loop's sensing);
4. + the scatter of the realized outflow: the meter realizes its command only on average; on the SUMO
   segment the outflow of a 30 s period deviates from the fixed rate's command by 184-328 veh/h RMS
   (seeds 1-2, `cosim sumo --controller open-loop --duration 1050`, q_out - q_cmd of the run's Result),
   modelled here as independent normal deviations per period (RMS 125 and 250 veh/h), added to the
   applied outflow of both laws with the same draws (paired by seed).

Metric: the SUMO table's speed std (per cell the standard deviation over time of its speed, median over
the cells, km/h) over the whole horizon and over the last two t_F (after the finite convergence time),
and the relative L2 norm of the deviation at the end. A run whose state leaves the admissible set (the
law's command drives the nonlinear plant to a vacuum: ``PlantBlowUp``) is reported as such. Prints a
table; --json the rows.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from cosim.controllers import make_controller
from cosim.loop import PlantWrapper
from cosim.scenarios import InitialCondition, get_scenario
from cosim.simulate import PDEPlant, pde_limits, simulate
from cosim.study.paired import t_interval
from models.arz import PlantBlowUp

ROOT = Path(__file__).resolve().parents[2]
CALIBRATION = ROOT / "cosim" / "sumo" / "presets" / "sumo-ngsim-4l_calibration.json"
KMH = 3.6


def meter_of(calibration: str | Path) -> tuple[float, float, float]:
    """(C, r_min, r_max) in veh/s of the SUMO plant a calibration file was made on (its ``sumo.config.meter``)."""
    m = json.loads(Path(calibration).read_text())["sumo"]["config"]["meter"]
    return float(m["capacity"]), float(m["r_min"]), float(m["r_max"])


class OutflowScatter(PlantWrapper):
    """The applied outflow = the command + N(0, sigma) per control period (veh/s), drawn from the seed."""

    def __init__(self, inner, sigma: float):
        super().__init__(inner)
        self.sigma = float(sigma)
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int = 0) -> None:
        self.inner.reset(seed)
        self._rng = np.random.default_rng(seed)

    def step(self, commands, dt):
        c = dict(commands)
        c["outlet"] = float(commands["outlet"]) + self._rng.normal(0.0, self.sigma)
        return self.inner.step(c, dt)


def speed_std(r, t_from: float = 0.0) -> float:
    keep = r.t >= t_from - 1e-9
    return float(np.median(np.std(r.v[keep], axis=0))) * KMH


def run(sc, name: str, row: int, sigma: float, seed: int, T: float):
    ctrl = make_controller(name, sc)
    if row in (1, 2):  # row 2's scenario carries the meter's limits
        return simulate(sc, ctrl)
    if row == 3:
        return simulate(sc, ctrl, control_period_s=30.0, sensing_window=30.0)
    plant = OutflowScatter(PDEPlant(sc), sigma)
    return simulate(plant, ctrl, T, 30.0, sensing_window=30.0, limits=pde_limits(sc), seed=seed)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/experiments/design_model_twin.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--calibration", default=str(CALIBRATION))
    ap.add_argument("--seeds", default="1-10", help="seeds of the outflow scatter (rows 4)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    lo, _, hi = a.seeds.partition("-")
    seeds = list(range(int(lo), int(hi or lo) + 1))
    C, r_min, r_max = meter_of(a.calibration)
    rows = []
    for amp in (0.1, 0.2, 0.3):
        base = get_scenario(a.calibration).with_(nx=40, ic=InitialCondition("stop-and-go", amp))
        t_F = base.model.t_F
        T = math.ceil(3 * t_F / 30.0) * 30.0
        free = base.with_(T=T)
        limited = free.with_(q_min=C - r_max, q_max=C - r_min)
        setups = [(1, free, 0.0), (2, limited, 0.0), (3, limited, 0.0),
                  (4, limited, 125.0 / 3600.0), (4, limited, 250.0 / 3600.0)]
        for row, sc, sigma in setups:
            per = {"open-loop": [], "backstepping": []}
            blew = {"open-loop": 0, "backstepping": 0}
            for seed in (seeds if row == 4 else [0]):
                got = {}
                for name in per:
                    try:
                        r = run(sc, name, row, sigma, seed, T)
                    except PlantBlowUp:
                        blew[name] += 1
                        continue
                    got[name] = (speed_std(r), speed_std(r, t_F), float(r.rel_norm[-1]))
                if len(got) == 2:  # pairs only
                    for name in per:
                        per[name].append(got[name])
            base_row = {"amplitude": amp, "row": row, "scatter_veh_h": sigma * 3600.0, "T_s": T, "t_F_s": t_F,
                        "blow_ups": blew}
            if not per["open-loop"]:
                rows.append({**base_row, "seeds": 0})
                continue
            ol, bs = np.array(per["open-loop"]), np.array(per["backstepping"])
            d = 100.0 * (bs[:, 0] / ol[:, 0] - 1.0)
            d_late = 100.0 * (bs[:, 1] / ol[:, 1] - 1.0)

            def ci(x):  # the paired protocol's 95 % t interval (one value: the value itself)
                m, lo, hi = t_interval(x)
                return [m, m] if x.size < 2 else [lo, hi]

            rows.append({**base_row, "seeds": len(ol),
                         "open_loop_speed_std_kmh": float(ol[:, 0].mean()), "backstepping_speed_std_kmh": float(bs[:, 0].mean()),
                         "diff_pct": float(d.mean()), "diff_ci95_pct": ci(d),
                         "diff_after_tF_pct": float(d_late.mean()), "diff_after_tF_ci95_pct": ci(d_late),
                         "open_loop_speed_std_after_tF_kmh": float(ol[:, 1].mean()),
                         "backstepping_speed_std_after_tF_kmh": float(bs[:, 1].mean()),
                         "rel_norm_final_open_loop": float(ol[:, 2].mean()), "rel_norm_final_backstepping": float(bs[:, 2].mean())})
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    names = {1: "as derived (no limits, CFL period, exact state)", 2: "+ meter range [C - r_max, C - r_min]",
             3: "+ 30 s period, 30 s Edie window", 4: "+ realized-outflow scatter"}
    print("| IC amplitude | setting | scatter (veh/h RMS) | seeds | speed std, open loop / backstepping (km/h) | "
          "backstepping vs open loop | after t_F | rel. norm at 3 t_F, open loop / backstepping |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        if not r["seeds"]:
            print(f"| {r['amplitude']:g} | {names[r['row']]} | {r['scatter_veh_h']:.0f} | 0 | backstepping: the plant "
                  f"blows up (vacuum) in {r['blow_ups']['backstepping']} run(s) | | | |")
            continue
        c, cl = r["diff_ci95_pct"], r["diff_after_tF_ci95_pct"]
        span = (lambda m, c: f"{m:+.1f} %" if r["seeds"] < 2 else f"{m:+.1f} % [{c[0]:+.1f}, {c[1]:+.1f}]")
        print(f"| {r['amplitude']:g} | {names[r['row']]} | {r['scatter_veh_h']:.0f} | {r['seeds']} | "
              f"{r['open_loop_speed_std_kmh']:.2f} / {r['backstepping_speed_std_kmh']:.2f} | {span(r['diff_pct'], c)} | "
              f"{span(r['diff_after_tF_pct'], cl)} | {r['rel_norm_final_open_loop']:.3f} / {r['rel_norm_final_backstepping']:.2e} |"
              + (f" (blow-ups: {r['blow_ups']})" if any(r["blow_ups"].values()) else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
