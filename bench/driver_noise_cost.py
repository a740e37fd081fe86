"""The cost of drifting headways (``SumoPlantConfig.driver_noise``): the default scenario with and without.

    PYTHONPATH=. .venv/bin/python bench/driver_noise_cost.py [--sigma 0.07] [--correlation 5] [--T 900]
                                                             [--repeat 3] [--json]

The default scenario's closed loop (exact backstepping, seed 1) with its IDM cars' headways drifting
against the same scenario with fixed headways, in one run (``cosim.bench.bench_plants``: interleaved
rounds, medians of the wall and CPU times; ``cpu_ratio`` above 1: the drift costs more).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

from calibration.cf_noise import HeadwayNoise
from cosim.bench import bench_plants
from cosim.sumo.scenarios import DEFAULT_SCENARIO, read_scenario, scenario_calibration


def measure(sigma: float, correlation: float, T: float, repeat: int) -> dict:
    noise = HeadwayNoise(sigma, correlation)
    with tempfile.TemporaryDirectory() as d:
        scen = read_scenario(DEFAULT_SCENARIO)
        name = f"{DEFAULT_SCENARIO}-drift"
        scen = {**{k: v for k, v in scen.items() if k != "path"}, "name": name, "calibration": f"{name}_calibration.json",
                "config": {**scen["config"], "driver_noise": noise.to_dict()}}
        path = Path(d) / f"{name}.json"
        path.write_text(json.dumps(scen))
        shutil.copy(scenario_calibration(DEFAULT_SCENARIO), Path(d) / f"{name}_calibration.json")
        rep = bench_plants(DEFAULT_SCENARIO, T=T, repeat=repeat, scenario=str(path))
    return {"driver_noise": noise.to_dict(), "with_drift_vs_fixed": rep}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigma", type=float, default=0.07)
    ap.add_argument("--correlation", type=float, default=5.0)
    ap.add_argument("--T", type=float, default=900.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rep = measure(a.sigma, a.correlation, a.T, a.repeat)
    print(json.dumps(rep, indent=1) if a.json else rep)


if __name__ == "__main__":
    main()
