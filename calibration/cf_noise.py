"""Drivers whose desired time headway drifts: the noise term of the IDM drivers.

SUMO's IDM is deterministic (it ignores ``sigma``): a follower fitted on its recorded pair brakes and
accelerates with less spread than the recorded driver behind the same leader. Human drivers do not
hold one headway; here each car driver's IDM headway drifts around its own value,

    tau_i(t) = tau_i exp(sigma w_i(t)),

w_i a unit-variance Ornstein-Uhlenbeck process with correlation time ``correlation_s``, redrawn every
``period_s`` seconds and held in between (w' = a w + sqrt(1 - a^2) z, a = exp(-period / correlation),
z standard normal; the first value is drawn from the stationary law). In SUMO the plant sets it with
``vehicle.setTau`` (``cosim.sumo.plant``); on the pairs ``calibration.cf_models.simulate_follower``
takes the same multipliers (``tau_scales``).

Its calibration on leader-follower pairs: ``calibration.cf_noise_fit``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["HeadwayNoise", "tau_scales", "ou_update"]


@dataclass(frozen=True)
class HeadwayNoise:
    """sigma: std of log tau; correlation_s: the process's correlation time (s); period_s: the interval
    at which a new value is set (s, a multiple of the step that uses it)."""

    sigma: float
    correlation_s: float
    period_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sigma) and 0.0 <= self.sigma <= 2.0):
            raise ValueError(f"headway noise sigma {self.sigma!r}: must be in [0, 2] (std of log tau)")
        if not (math.isfinite(self.correlation_s) and self.correlation_s > 0):
            raise ValueError(f"headway noise correlation_s {self.correlation_s!r}: must be > 0 s")
        if not (math.isfinite(self.period_s) and 0 < self.period_s <= self.correlation_s * 10):
            raise ValueError(f"headway noise period_s {self.period_s!r}: must be in (0, 10 correlation_s] s")

    @property
    def decay(self) -> float:
        return math.exp(-self.period_s / self.correlation_s)

    def to_dict(self) -> dict:
        return {"sigma": self.sigma, "correlation_s": self.correlation_s, "period_s": self.period_s}

    @classmethod
    def from_dict(cls, d: dict) -> "HeadwayNoise":
        unknown, missing = set(d) - {"sigma", "correlation_s", "period_s"}, {"sigma", "correlation_s"} - set(d)
        if unknown or missing:
            raise ValueError(f"headway noise: unknown keys {sorted(unknown)}, missing {sorted(missing)}; "
                             "keys: sigma, correlation_s, period_s (optional, 1 s)")
        vals = [d["sigma"], d["correlation_s"], d.get("period_s", 1.0)]
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            raise ValueError(f"headway noise: sigma, correlation_s and period_s must be numbers, got {vals!r}")
        return cls(*(float(v) for v in vals))


def ou_update(w, z, noise: HeadwayNoise):
    """The next values of the processes w (arrays or numbers; NaN: not started, then the stationary draw z)."""
    a = noise.decay
    nxt = a * w + math.sqrt(1.0 - a * a) * z
    return np.where(np.isnan(w), z, nxt)


def tau_scales(noise: HeadwayNoise, n: int, step: float, rng: np.random.Generator) -> np.ndarray:
    """The multipliers exp(sigma w) of one driver at n steps of ``step`` s (new value every period)."""
    k = int(round(noise.period_s / step))
    if k < 1 or abs(k * step - noise.period_s) > 1e-9:
        raise ValueError(f"headway noise period {noise.period_s:g} s is not a multiple of the step {step:g} s")
    m = -(-n // k)
    z = rng.standard_normal(m)
    w, prev = np.empty(m), math.nan  # not started: the first value from the stationary law
    for i in range(m):
        prev = w[i] = float(ou_update(prev, z[i], noise))
    return np.repeat(np.exp(noise.sigma * w), k)[:n]
