"""The interface every plant produces and every controller consumes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """Fields sensed at time t on cell centres.

    x: cell centres (m), rho: density (veh/m), v: speed (m/s), q: flow (veh/s),
    q_in: measured inflow at x = 0 (veh/s), t: time stamp (s). The PDE plants produce it from
    their state, the SUMO plant from Edie fields of vehicle trajectories.
    """

    t: float
    x: np.ndarray
    rho: np.ndarray
    v: np.ndarray
    q: np.ndarray
    q_in: float

    def __post_init__(self) -> None:
        n = self.x.shape[0]
        for name in ("rho", "v", "q"):
            a = getattr(self, name)
            if a.shape != (n,):
                raise ValueError(f"measurement field {name} has shape {a.shape}, expected ({n},)")
