"""Search for SUMO vehicle-type / demand parameters whose open loop matches I-80 (docs/sumo.md).

    PYTHONPATH=. python bench/realism_search.py CANDIDATES.json [--seeds 0] [--workers 2] [--warmup 600]

CANDIDATES.json: a list of {"name": ..., "car": {VehicleType fields}, "cf_params": {...},
"main_before", "main_after", "ramp", "q_out", "warmup", "meter": {MeterParams fields}, "network": {...},
"truck": {...}, "truck_cf_params": {...}, "truck_share", "variants": [{"id", "share", "car": {...},
"cf_params": {...}, "cf_replace"}] (further car types: copies of the candidate's car with these overrides; its
cf_params replaced instead of updated with cf_replace), "sumo_args": [...] (extra SUMO options, e.g. a
device), "depart_speed" (the demand's), "base": preset} overrides of a preset (default
sumo-strong-waves); prints one line of ratios per candidate and seed with the objective J = max |log ratio|
over the eight statistics, and appends JSON lines to --log (default realism_search.jsonl).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import math
import multiprocessing
import sys
from dataclasses import replace

from cosim.sumo.realism import STAT_KEYS, i80_stats, in_range, ratios, sumo_stats
from cosim.sumo.scenarios import load_sumo_scenario
from sumo_net.demand import DemandProfile
from sumo_net.vtypes import CarVariant


def build(c: dict, base: str = "sumo-strong-waves"):
    cfg = load_sumo_scenario(c.get("base", base))
    car = cfg.demand.mix.car
    cf = dict(car.cf_params)
    if "cf_params" in c:
        cf = dict(c["cf_params"]) if c.get("cf_replace") else {**cf, **c["cf_params"]}
    car = replace(car, **c.get("car", {}), cf_params=tuple(cf.items()))
    truck = cfg.demand.mix.truck
    if "truck" in c or "truck_cf_params" in c:
        tcf = {**dict(truck.cf_params), **c.get("truck_cf_params", {})}
        truck = replace(truck, **c.get("truck", {}), cf_params=tuple(tcf.items()))
    variants = cfg.demand.mix.variants
    if "variants" in c:  # [{"id", "share", "car": {...}, "cf_params": {...}}]: each a copy of the car, overridden
        variants = tuple(CarVariant(replace(car, id=v["id"], **v.get("car", {}), cf_params=tuple(
            (v["cf_params"] if v.get("cf_replace") else {**cf, **v.get("cf_params", {})}).items())), v["share"])
                         for v in c["variants"])
    mix = replace(cfg.demand.mix, car=car, truck=truck, truck_share=c.get("truck_share", cfg.demand.mix.truck_share),
                  variants=variants)
    warm = c.get("warmup", cfg.warmup)
    dem = cfg.demand
    main = DemandProfile.step(c.get("main_before", dem.mainline.base), c.get("main_after", dem.mainline.high), warm)
    ramp = DemandProfile.constant(c.get("ramp", dem.ramp.base))
    dem = replace(dem, mainline=main, ramp=ramp, mix=mix, depart_speed=c.get("depart_speed", dem.depart_speed))
    net = replace(cfg.network, **c.get("network", {}))
    meter = replace(cfg.meter, **c.get("meter", {}))
    return replace(cfg, demand=dem, network=net, meter=meter, warmup=warm, warmup_q_out=c.get("q_out", cfg.q_warmup),
                   step_length=c.get("step_length", cfg.step_length),
                   sumo_args=tuple(c.get("sumo_args", cfg.sumo_args)))


def objective(r: dict) -> float:
    """The search objective: the largest |log(SUMO / I-80)| over the eight ratios (inf if one is undefined)."""
    vals = [r[k] for k in STAT_KEYS]
    return max(abs(math.log(v)) if (math.isfinite(v) and v > 0) else math.inf for v in vals)


def one(c: dict, seed: int, T: float) -> dict:
    s = sumo_stats(build(c, c.get("base", "sumo-strong-waves")), seed=seed, T=T, isolated=False)
    s.pop("spots")
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("candidates")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--T", type=float, default=1000.0)
    ap.add_argument("--log", default="realism_search.jsonl")
    a = ap.parse_args(argv)
    cands = json.load(open(a.candidates))
    seeds = [int(s) for s in a.seeds.split(",")]
    real = i80_stats()
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(a.workers, mp_context=ctx, max_tasks_per_child=1) as ex:
        futs = {ex.submit(one, c, s, a.T): (c, s) for c in cands for s in seeds}
        for f in concurrent.futures.as_completed(futs):
            c, s = futs[f]
            try:
                st = f.result()
            except Exception as e:  # noqa: BLE001 - report and go on
                print(c["name"], s, "FAILED", e, flush=True)
                continue
            r = ratios(st, real)
            ok = all(map(in_range, r.values()))
            obj = objective(r)
            print(f"{c['name']:28s} s{s} J={obj:.3f} " + " ".join(f"{k[:8]}={r[k]:.2f}" for k in STAT_KEYS)
                  + f" end={st['end_speed_kmh']:.0f}kmh out={st['outflow_veh_h']:.0f} {'OK' if ok else ''}", flush=True)
            with open(a.log, "a") as fh:
                fh.write(json.dumps({"cand": c, "seed": s, "stats": st, "ratios": r, "ok": ok,
                                     "objective": obj}, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
