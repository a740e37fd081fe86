"""Candidates for bench/realism_search.py, second search (docs/sumo.md, "The search"): overrides of the
sumo-ngsim preset with a controllable open loop (ramp demand 0.12 veh/s, open-loop rate r = 0.14 veh/s).

    python bench/realism_candidates2.py grid > grid.json          # physics-spread start (W99, IDM, EIDM)
    python bench/realism_candidates2.py local BEST.json N SEED > local.json   # random steps around BEST
"""

import json
import sys

import numpy as np

RAMP, RATE, C_NOMINAL = 0.12, 0.14, 1.02  # veh/s; C is nominal here (r = C - q_out is what the plant sees)


def common(ramp=RAMP, rate=RATE, **kw) -> dict:
    c = {"base": "sumo-ngsim", "main_before": 1.5, "main_after": 1.05, "ramp": ramp,
         "meter": {"capacity": C_NOMINAL}, "q_out": round(C_NOMINAL - rate, 3)}
    c.update(kw)
    return c


def w99(name, minGap, cc1, cc2=8.0, accel=3.0, cc4=-1.0, cc5=1.0, cc7=0.25, cc8=3.5, cc9=None, **kw) -> dict:
    car = {"accel": accel, "minGap": minGap, "carFollowModel": "W99", **kw.pop("car", {})}
    cf = {"cc0": minGap, "cc1": cc1, "cc2": cc2, "cc4": cc4, "cc5": cc5, "cc7": cc7, "cc8": cc8}
    if cc9 is not None:
        cf["cc9"] = cc9  # acceleration at 80 km/h (SUMO default 1.5 m/s^2); cc8 the one from standstill
    return common(name=name, car=car, cf_params=cf, cf_replace=True, **kw)


def idm(name, model, accel, decel, tau, minGap, delta=4.0, **kw) -> dict:
    car = {"carFollowModel": model, "accel": accel, "decel": decel, "tau": tau, "minGap": minGap, **kw.pop("car", {})}
    cf = {"delta": delta, **kw.pop("cf", {})}
    return common(name=name, car=car, cf_params=cf, cf_replace=True, **kw)


def grid() -> list[dict]:
    out = []
    for mg in (4.0, 5.0):
        for cc1 in (1.5, 1.7, 1.9):
            for cc2 in (5.0, 8.0):
                out.append(w99(f"w99 mg{mg:g} cc1{cc1:g} cc2{cc2:g}", mg, cc1, cc2, accel=3.5))
    base = dict(minGap=4.5, cc1=1.7, cc2=8.0, accel=3.5)
    out.append(w99("w99 base trucks0.1", **base, truck_share=0.1))
    out.append(w99("w99 base sf0.15", **base, car={"speedFactor": "normc(1,0.15,0.7,1.3)"}))
    out.append(w99("w99 base asl0.5", **base, car={"actionStepLength": 0.5}))
    out.append(w99("w99 base cc4/5 0.7", **{**base, "cc4": -0.7, "cc5": 0.7}))
    out.append(w99("w99 base cc4/5 1.5", **{**base, "cc4": -1.5, "cc5": 1.5}))
    out.append(w99("w99 base cc8 2", **base, cc8=2.0))
    out.append(w99("w99 base cc7 0.5", **base, cc7=0.5))
    out.append(w99("w99 base lcA3", **base, car={"lcAssertive": 3.0}))
    for a, b, T, mg in ((0.8, 2.0, 1.5, 3.0), (1.0, 2.0, 1.2, 2.0), (0.6, 1.5, 1.8, 3.0), (1.2, 2.5, 1.4, 4.0),
                        (0.8, 1.5, 1.6, 2.0)):
        out.append(idm(f"IDM a{a:g} b{b:g} T{T:g} mg{mg:g}", "IDM", a, b, T, mg))
    for a, b, T, mg in ((0.8, 2.0, 1.5, 3.0), (1.0, 2.0, 1.2, 2.0), (0.6, 1.5, 1.8, 3.0)):
        out.append(idm(f"EIDM a{a:g} b{b:g} T{T:g} mg{mg:g}", "EIDM", a, b, T, mg))
    return out


STEPS = {  # parameter path -> (step, lower, upper)
    ("car", "minGap"): (0.5, 2.0, 7.0), ("cf_params", "cc1"): (0.1, 0.9, 2.3), ("cf_params", "cc2"): (1.0, 2.0, 12.0),
    ("car", "accel"): (0.25, 1.5, 5.0), ("cf_params", "cc4"): (0.2, -2.0, -0.2), ("cf_params", "cc7"): (0.1, 0.05, 1.0),
    ("cf_params", "cc8"): (0.5, 1.0, 8.0), ("cf_params", "cc9"): (0.5, 0.5, 5.0), ("main_after",): (0.03, 0.95, 1.2), ("truck_share",): (0.04, 0.0, 0.3),
}


def local(best: dict, n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    keys = [k for k in STEPS if (k[0] in best and (len(k) == 1 or k[1] in best[k[0]])) or k == ("truck_share",)]
    out = []
    for i in range(n):
        c = json.loads(json.dumps(best))
        for k in rng.choice(len(keys), size=min(2, len(keys)), replace=False):
            path = keys[k]
            step, lo, hi = STEPS[path]
            d = c if len(path) == 1 else c[path[0]]
            v = d.get(path[-1], 0.0) + step * float(rng.choice([-2, -1, 1, 2]))
            d[path[-1]] = round(float(np.clip(v, lo, hi)), 3)
        if "cc0" in c.get("cf_params", {}):
            c["cf_params"]["cc0"] = c["car"]["minGap"]
        if "cc5" in c.get("cf_params", {}) and "cc4" in c["cf_params"]:
            c["cf_params"]["cc5"] = -c["cf_params"]["cc4"]
        c["name"] = f"loc{seed}-{i} " + best["name"][:14]
        out.append(c)
    return out


if __name__ == "__main__":
    if sys.argv[1] == "grid":
        json.dump(grid(), sys.stdout, indent=0)
    else:
        json.dump(local(json.load(open(sys.argv[2])), int(sys.argv[3]), int(sys.argv[4])), sys.stdout, indent=0)
