"""The drifting headway of the IDM car drivers in the SUMO plant (``SumoPlantConfig.driver_noise``).

Every ``period_s`` the plant calls ``HeadwayDrift.update`` after the SUMO step: every running car whose
type drives IDM gets tau = its type's tau x exp(sigma w), w its own Ornstein-Uhlenbeck process
(``calibration.cf_noise``; drawn from the stationary law at the car's first update), through SUMO's
``vehicle.setTau`` (which gives the car its own copy of the type). Trucks and other models keep their
headway. The draws come from a generator seeded by the run's seed, apart from the demand's stream.
"""

from __future__ import annotations

import math

import numpy as np

from calibration.cf_noise import HeadwayNoise, ou_update

__all__ = ["HeadwayDrift"]

_STREAM = 0x68656164  # the noise's own stream of the run seed


class HeadwayDrift:
    def __init__(self, noise: HeadwayNoise, mix, step: float, seed: int):
        self.noise = noise
        self.every = int(round(noise.period_s / step))
        self.tau = {vt.id: vt.tau for vt in mix.types()  # the cars and their HOV twins, not the truck
                    if vt.carFollowModel == "IDM" and vt.id != mix.truck.id}
        self.rng = np.random.default_rng([int(seed), _STREAM])
        self.state: dict[str, tuple[float, float]] = {}  # car id -> (its type's tau, w)
        self.steps = 0
        self.updates = 0

    def update(self, vehicle) -> None:
        """After one SUMO step (vehicle: the backend's vehicle domain): a new headway every period."""
        self.steps += 1
        if self.steps % self.every:
            return
        ids = vehicle.getIDList()
        old = self.state
        tau0 = [old[v][0] if v in old else self.tau.get(vehicle.getTypeID(v)) for v in ids]
        prev = np.array([old[v][1] if v in old else np.nan for v in ids], dtype=float)
        w = ou_update(prev, self.rng.standard_normal(len(ids)), self.noise)
        self.state = dict(zip(ids, zip(tau0, w.tolist())))
        sigma = self.noise.sigma
        for vid, t0, wi in zip(ids, tau0, w.tolist()):
            if t0 is not None:
                vehicle.setTau(vid, t0 * math.exp(sigma * wi))
        self.updates += 1
