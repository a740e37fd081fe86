"""Fixed speed limits: every speed-limit zone (the inlet's and each gantry's) at one limit, the meter at its
fixed rate. The static limit a road operator posts; beside a feedback law that holds its zones at their
lowest limit, it separates what the law's feedback adds from what the limit alone does."""

from __future__ import annotations

import math

from .fd import DesignModel
from .measurement import Measurement

V_FIXED = 50.0 / 3.6  # m/s: the lowest limit of the default scenario's zones


class FixedLimits:
    """Commands {"outlet": q*, "<zone>_limit": v_limit (m/s)} for the inlet zone and every gantry, at every
    period; the plant shows the limit as a sign does (rounded within the zone's range)."""

    name = "fixed-limits"

    def __init__(self, model: DesignModel, gantries: tuple[float, ...] = (), v_limit: float = V_FIXED):
        if not (math.isfinite(v_limit) and v_limit > 0):
            raise ValueError(f"fixed-limits: the limit must be a positive speed (m/s), got {v_limit!r}")
        self.model, self.v_limit = model, float(v_limit)
        self.zones = ("inlet", *(f"gantry{k + 1}" for k in range(len(gantries))))
        self.actuators = ("outlet", *(f"{z}_limit" for z in self.zones))

    def reset(self) -> None:
        """Nothing to forget: the command does not depend on the past."""

    def command(self, t: float, m: Measurement) -> dict:
        return {"outlet": self.model.eq.q_star, **{f"{z}_limit": self.v_limit for z in self.zones}}
