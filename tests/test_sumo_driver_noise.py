"""The drifting headway of the IDM cars in the SUMO plant (``SumoPlantConfig.driver_noise``)."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("libsumo")

from sumo_marks import needs_sumo  # noqa: E402

from calibration.cf_noise import HeadwayNoise  # noqa: E402
from cosim.sumo.config import SumoPlantConfig  # noqa: E402
from sumo_net.demand import DemandParams, DemandProfile  # noqa: E402
from sumo_net.vtypes import DEFAULT_CAR, CarVariant, VehicleMix  # noqa: E402

NOISE = HeadwayNoise(0.2, 5.0, 1.0)
IDM = dataclasses.replace(DEFAULT_CAR, id="idm0", carFollowModel="IDM", tau=1.0, cf_params=())
MIX = VehicleMix(car=IDM, truck_share=0.15,
                 variants=(CarVariant(dataclasses.replace(IDM, id="idm1", tau=1.6), 0.5),))


def noisy_config(noise=NOISE) -> SumoPlantConfig:
    demand = DemandParams(mainline=DemandProfile.constant(1.0), ramp=DemandProfile.constant(0.1), mix=MIX)
    return SumoPlantConfig(demand=demand, warmup=300.0, driver_noise=noise)


PROBE = """
import json, sys
from cosim.sumo.config import SumoPlantConfig
from cosim.sumo.plant import SumoPlant
cfg = SumoPlantConfig.from_dict(json.loads(sys.argv[1]))
p = SumoPlant(cfg)
p.reset(seed=int(sys.argv[2]))
veh = p._ls.vehicle
out = {v: [veh.getTypeID(v).split("@")[0], veh.getTau(v)] for v in veh.getIDList()}
p.close()
print(json.dumps(out))
"""


def _taus(cfg: SumoPlantConfig, seed: int) -> dict:
    r = subprocess.run([sys.executable, "-c", PROBE, json.dumps(cfg.to_dict()), str(seed)], capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@needs_sumo
def test_the_cars_headways_drift_with_the_stated_spread_and_trucks_keep_theirs():
    taus = _taus(noisy_config(), seed=3)
    base = {"idm0": 1.0, "idm1": 1.6}
    logs = [np.log(t / base[k]) for k, t in taus.values() if k in base]
    trucks = [t for k, t in taus.values() if k not in base]
    assert len(logs) > 80 and trucks
    assert np.std(logs) == pytest.approx(NOISE.sigma, rel=0.2)
    assert abs(np.mean(logs)) < 0.05
    assert len(set(trucks)) == 1  # every truck keeps its type's headway
    assert _taus(noisy_config(), seed=3) == taus  # seeded by the run's seed
    assert _taus(noisy_config(), seed=4) != taus
    fixed = _taus(noisy_config(None), seed=3)
    assert {round(t, 9) for k, t in fixed.values() if k == "idm0"} == {1.0}


def test_the_noise_round_trips_and_bad_values_are_refused():
    cfg = noisy_config()
    assert SumoPlantConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert "driver_noise" not in noisy_config(None).to_dict()  # digests of fixed-headway plants unchanged
    with pytest.raises(ValueError, match="multiple of the step"):
        noisy_config(HeadwayNoise(0.2, 5.0, 0.75))
    for bad in ({"sigma": 3, "correlation_s": 5}, [0.1, 5], {"sigma": 0.1, "correlation_s": 5, "x": 1}):
        d = cfg.to_dict()
        d["driver_noise"] = bad
        with pytest.raises(ValueError, match="noise"):
            SumoPlantConfig.from_dict(d)
