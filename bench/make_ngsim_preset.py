"""Write cosim/sumo/presets/sumo-ngsim.json from the chosen search candidate (docs/sumo.md, "Realism").

    PYTHONPATH=. python bench/make_ngsim_preset.py
"""

from dataclasses import replace

from cosim.sumo.scenarios import PRESETS, write_scenario

from realism_search import build  # bench/ is on sys.path when run as a script

# the chosen candidate of bench/realism_search.py (see bench/realism_search_log.jsonl)
CHOSEN = {"car": {"accel": 3.0, "minGap": 5.0},
          "cf_params": {"cc0": 5.0, "cc1": 1.3, "cc2": 8.0, "cc4": -1.0, "cc5": 1.0, "cc7": 0.25, "cc8": 3.5},
          "cf_replace": True, "main_before": 1.5, "main_after": 1.05, "q_out": 0.90}
# bottleneck discharge of the chosen open loop (seed 0): outflow 3485 veh/h + ramp 180 veh/h = 1.02 veh/s;
# the open-loop command keeps the ramp rate of the search run, r = C - q_out = 0.05 veh/s
CAPACITY = 1.02


def main() -> None:
    cfg = build(CHOSEN)
    cfg = replace(cfg, meter=replace(cfg.meter, capacity=CAPACITY), warmup_q_out=round(CAPACITY - 0.05, 3))
    write_scenario(PRESETS / "sumo-ngsim.json", "sumo-ngsim", cfg,
                   "Calibrated to NGSIM I-80 stop-and-go (cosim sumo-realism): W99 with cc1 = 1.3 s, minGap = cc0 = "
                   "5 m, cc2 = 8 m, cc4/cc5 = -1/+1, accel 3 m/s^2; mainline 1.5 -> 1.05 veh/s at the end of the 600 s "
                   "warm-up; open loop at ramp rate 0.05 veh/s. docs/sumo.md, Realism.")


if __name__ == "__main__":
    main()
