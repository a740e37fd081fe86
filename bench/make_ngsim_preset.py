"""Write cosim/sumo/presets/sumo-ngsim.json from the chosen search candidate (docs/sumo.md, "Realism").

    PYTHONPATH=. python bench/make_ngsim_preset.py            # measures C first (about 1 min)

The meter capacity C is measured on the chosen plant with ``measure_capacity`` (ramp closed, mainline
oversaturated, 600 s warm-up + 1800 s, seed 0), as for sumo-strong-waves; the open-loop command is
q_out = C - RATE, so the open loop meters at r = RATE (in the interior of [r_min, r_max]) against a ramp
demand RAMP < RATE (the ramp queue stays bounded).
"""

import concurrent.futures
import json
import multiprocessing
from dataclasses import replace

from cosim.sumo.runner import measure_capacity
from cosim.sumo.scenarios import PRESETS, write_scenario

from realism_search import build  # bench/ is on sys.path when run as a script

RAMP, RATE = 0.08, 0.09  # veh/s: ramp demand and the open-loop metering rate
# the chosen candidate of bench/realism_search.py (bench/realism_search_log.jsonl, docs/sumo.md "The search")
CHOSEN = {"car": {"accel": 4.5, "minGap": 6.0, "carFollowModel": "W99"},
          "cf_params": {"cc0": 6.0, "cc1": 1.4, "cc2": 8.0, "cc4": -1.0, "cc5": 1.0, "cc7": 0.25, "cc8": 4.5,
                        "cc9": 2.0},
          "cf_replace": True, "main_before": 1.5, "main_after": 1.05, "ramp": RAMP,
          "network": {"segment_length": 2000.0}}
DESCRIPTION = ("Calibrated to NGSIM I-80 stop-and-go (cosim sumo-realism): 2000 m segment, W99 with cc1 = 1.4 s, "
               "minGap = cc0 = 6 m, cc2 = 8 m, cc4/cc5 = -1/+1, cc8/cc9 = 4.5/2.0 m/s^2, accel 4.5 m/s^2; mainline "
               "1.5 -> 1.05 veh/s at the end of the 600 s warm-up; ramp demand 0.08 veh/s; open loop at "
               "r = 0.09 veh/s (q_out = C - 0.09, C measured). docs/sumo.md, Realism.")


def main() -> None:
    cfg = build(CHOSEN)
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=ctx) as ex:  # libsumo: one run per process
        cap = ex.submit(measure_capacity, cfg, 0, 1800.0).result()
    print(json.dumps(cap))
    C = round(cap["capacity"], 3)
    cfg = replace(cfg, meter=replace(cfg.meter, capacity=C), warmup_q_out=round(C - RATE, 3))
    write_scenario(PRESETS / "sumo-ngsim.json", "sumo-ngsim", cfg, DESCRIPTION)


if __name__ == "__main__":
    main()
