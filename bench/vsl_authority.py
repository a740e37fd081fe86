"""Authority of the VSL zone (docs/sumo.md, "Inlet actuator"): free-flowing arrivals of 0.6 veh/s on
sumo-strong-waves-vsl, the limit stepped 100 -> 30 -> 100 km/h at 300 s and 600 s of control (seed 1);
prints the limit, the inflow at x = 0 and the zone density per 30 s period. Run: python -m bench.vsl_authority"""
import json
from dataclasses import replace
import numpy as np
from cosim.sumo.runner import run_sumo
from cosim.sumo.scenarios import load_sumo_scenario
from sumo_net.demand import DemandProfile

class Steps:
    name = "vsl-steps"
    actuators = ("inlet", "outlet")
    def command(self, t, m):
        low = 300.0 <= t < 600.0
        return {"inlet": 0.0 if low else 100.0, "outlet": 0.75}
    def reset(self):
        pass

cfg = load_sumo_scenario("sumo-strong-waves-vsl")
q_arr = 0.6
cfg = replace(cfg, warmup=300.0, demand=replace(cfg.demand, mainline=DemandProfile.constant(q_arr),
                                                 ramp=DemandProfile.constant(0.1)))
out = run_sumo(cfg, Steps(), T=900.0, dt=30.0, seed=1)
print(json.dumps({"t": out.t[:-1].tolist(), "v_limit_kmh": np.round(out.extras["v_limit"] * 3.6).tolist(),
                  "q_in_veh_h": np.round(out.extras["q_in"] * 3600).tolist(),
                  "rho_zone_veh_km": np.round(out.extras["rho_zone"] * 1000, 1).tolist(),
                  "ttt_upstream_veh_h": out.summary["ttt_upstream_veh_h"]}))
