"""Experiment (tuning, stated as such): exact backstepping with its feedback scaled by a factor g,
q = q* + g (q_backstepping - q*), on a SUMO scenario, paired by seed against the fixed-rate meter runs of a
finished comparison (the same scenario, horizon, control period and vehicle mode: common random numbers).

    PYTHONPATH=. .venv/bin/python bench/experiments/detuned.py --baseline out/headline --gain 0.5 --seeds 1-8

Writes OUT/detuned_g<gain>_seed<s>.json (run summaries) and prints the paired table (% of the fixed rate,
95 % t intervals). Not a registry controller: the derived law has no gain to tune (docs/sumo.md).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
from pathlib import Path

import numpy as np

from cosim.study.paired import PAIRED_METRICS, format_paired, paired_table
from cosim.study.sumo_compare import build_controller, design_scenario, plant_config
from cosim.sumo.runner import run_sumo


class Detuned:
    """q* + gain (inner(t, m) - q*): the inner law's feedback scaled."""

    def __init__(self, inner, q_star: float, gain: float):
        self.inner, self.q_star, self.gain = inner, float(q_star), float(gain)
        self.name = f"backstepping-x{gain:g}"

    def command(self, t, m):
        return self.q_star + self.gain * (self.inner.command(t, m) - self.q_star)

    def reset(self):
        self.inner.reset()


def one(seed: int, gain: float, T: float, dt: float, scenario: str) -> dict:
    design = design_scenario(None, scenario)
    config = plant_config(scenario, vehicles="all")
    ctrl = Detuned(build_controller("backstepping", design, config, scenario), design.eq.q_star, gain)
    s = dict(run_sumo(config, ctrl, T=T, dt=dt, seed=seed).summary)
    s.update(controller=ctrl.name, seed=seed,
             speed_std=math.sqrt(s["speed_var"]) if np.isfinite(s.get("speed_var", np.nan)) else math.nan)
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/experiments/detuned.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", required=True, help="a finished sumo-compare folder with open-loop runs")
    ap.add_argument("--gain", type=float, default=0.5)
    ap.add_argument("--seeds", default="1-8")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="out/detuned")
    a = ap.parse_args(argv)
    lo, hi = (int(x) for x in a.seeds.split("-"))
    seeds = list(range(lo, hi + 1))
    rep = json.loads((Path(a.baseline) / "compare.json").read_text())
    T, dt, scenario = rep["T_s"], rep["dt_s"], rep["scenario"]
    base = [json.loads((Path(a.baseline) / "runs" / f"open-loop_seed{s}" / "case.json").read_text()) for s in seeds]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with concurrent.futures.ProcessPoolExecutor(a.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        rows = list(ex.map(one, seeds, [a.gain] * len(seeds), [T] * len(seeds), [dt] * len(seeds), [scenario] * len(seeds)))
    for r in rows:
        (out / f"detuned_g{a.gain:g}_seed{r['seed']}.json").write_text(json.dumps(r, indent=1, default=float))
    name = rows[0]["controller"]
    table = paired_table(base + rows, ["open-loop", name], "open-loop", PAIRED_METRICS)
    print(f"scenario {scenario}, {T:g} s, seeds {a.seeds}, gain {a.gain:g}")
    print(format_paired(table, PAIRED_METRICS, PAIRED_METRICS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
