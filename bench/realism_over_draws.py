"""The realism of a driver population rather than of one draw of it: seed s of the open loop runs with
its own draw of the scenario's driver types (draw seed 1000 + s, the scenario's number of types, from the
population its ``drivers`` block records: the plant's ``driver_draw``; a scenario that draws per run
already is run as it is); the report is the one of ``cosim sumo-realism --seeds --json``
(``seeds_report``: medians over the seeds, their intervals, the targets; docs/results.md, "One draw of
the drivers is not the population").

    PYTHONPATH=. python bench/realism_over_draws.py [--scenario sumo-ngsim-idm] [--seeds 0-19] [--json]

Two seeds at a time, each in its own SUMO process (libsumo).
"""

from __future__ import annotations

import argparse
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

from cosim.sumo.drivers import driver_draw
from cosim.study.seed_sets import parse_seeds
from cosim.study.sumo_compare import plant_digest
from cosim.study.sumo_realism import seeds_report
from cosim.sumo.realism import RATIO_KEYS, SEED_KEYS, SUMO_DURATION, i80_stats, ratios, sumo_stats
from cosim.sumo.scenarios import load_sumo_scenario, read_scenario, scenario_name
from models.jsonio import dumps


def redrawn(scenario: str):
    """The scenario's plant with its car types drawn afresh for every run (``SumoPlantConfig.driver_draw``:
    draw seed 1000 + the run's seed, ``DRAW_SEED_OFFSET``), from the population its drivers block records."""
    d = read_scenario(scenario)
    drivers = d.get("drivers")
    if not drivers:
        raise SystemExit(f"--scenario {scenario}: has no drivers block (cosim sumo-drivers --scenario-out makes one)")
    cfg = load_sumo_scenario(scenario)
    if cfg.driver_draw is not None:
        return cfg
    return replace(cfg, driver_draw=driver_draw(drivers, cfg.step_length))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/realism_over_draws.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="sumo-ngsim-idm")
    ap.add_argument("--seeds", default="0-19", help="seeds A-B (default 0-19, development seeds)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    seeds, real, cfg = parse_seeds(a.seeds), i80_stats(), redrawn(a.scenario)

    def one(seed: int) -> dict:
        model = sumo_stats(cfg, seed=seed)
        return {"seed": seed, "draw_seed": cfg.driver_draw.draw_seed(seed), "ratios": ratios(model, real),
                "sumo": {k: model[k] for k in SEED_KEYS}}

    with ThreadPoolExecutor(2) as ex:
        per = {r["seed"]: r for r in ex.map(one, seeds)}
    plant = {**plant_digest(cfg), "driver_types": f"redrawn, draw seed {cfg.driver_draw.seed_offset} + seed"}
    rep = seeds_report(scenario_name(a.scenario), per, seeds, SUMO_DURATION, real, plant)  # as cosim sumo-realism
    if a.json:
        print(dumps(rep))
        return 0
    print(f"{rep['scenario']}, seeds {a.seeds}, each with its own draw of the driver types:")
    for k in RATIO_KEYS:
        t, v = rep["targets"].get(k), rep["ratios"][k]
        band = "" if t is None else f"{t['kind']} in [{t['range'][0]:g}, {t['range'][1]:g}]"
        print(f"  {k:28s} {v:7.3f}  {band}")
    missed = sorted(k for k, t in rep["targets"].items() if not t["pass"])
    print(f"  missed: {', '.join(missed) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
