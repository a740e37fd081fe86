"""Random candidates for bench/realism_search.py (seeded): Krauss and W99 vehicle types, the open-loop
ramp rate and the mainline demand. ``python bench/realism_candidates.py N SEED > candidates.json``"""

import json
import sys

import numpy as np


def candidates(n: int, seed: int) -> list[dict]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        r = float(np.round(rng.uniform(0.05, 0.15), 3))
        common = {"main_before": 1.5, "main_after": float(np.round(rng.uniform(1.0, 1.15), 3)), "q_out": round(0.95 - r, 3)}
        if rng.uniform() < 0.6:
            car = {"carFollowModel": "Krauss", "tau": float(np.round(rng.uniform(1.0, 1.8), 2)),
                   "minGap": float(np.round(rng.uniform(2.0, 5.0), 2)), "sigma": float(np.round(rng.uniform(0.0, 0.6), 2)),
                   "accel": float(np.round(rng.uniform(1.0, 2.6), 2))}
            if rng.uniform() < 0.3:
                car["actionStepLength"] = 1.0
            c = {"car": car, "cf_params": {}, "cf_replace": True}
        else:
            car = {"minGap": float(np.round(rng.uniform(2.5, 6.0), 2))}
            cf = {"cc1": float(np.round(rng.uniform(0.5, 1.3), 2)), "cc2": float(np.round(rng.uniform(1.0, 5.0), 2)),
                  "cc7": 0.25, "cc8": float(np.round(rng.uniform(2.0, 3.5), 2))}
            c = {"car": car, "cf_params": cf, "cf_replace": True}
        c.update(common)
        c["name"] = f"rand{seed}-{i}"
        out.append(c)
    return out


if __name__ == "__main__":
    json.dump(candidates(int(sys.argv[1]), int(sys.argv[2])), sys.stdout, indent=0)
