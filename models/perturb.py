"""Perturbations for robustness studies, as wrappers around any controller.

- SensorPerturbation: the controller sees the measurement of `delay` seconds ago (zero-order hold on
  the sampled history) with multiplicative Gaussian noise of relative std `noise` on rho and v
  (q recomputed as rho v, so the perturbed fields stay consistent).
- Quantized: the command is rounded to a multiple of `step` veh/s (e.g. a meter with discrete rates).
Every random choice comes from a numpy Generator seeded by the caller; reset() restarts it.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from .measurement import Measurement


class SensorPerturbation:
    def __init__(self, inner, noise: float = 0.0, delay: float = 0.0, seed: int = 0):
        if not (noise >= 0.0 and math.isfinite(noise)):
            raise ValueError(f"sensor noise must be a non-negative relative std, got {noise!r}")
        if not (delay >= 0.0 and math.isfinite(delay)):
            raise ValueError(f"sensor delay must be non-negative (s), got {delay!r}")
        self.inner, self.noise, self.delay, self.seed = inner, float(noise), float(delay), int(seed)
        self.name = inner.name
        self.reset()

    def reset(self) -> None:
        self.inner.reset()
        self._rng = np.random.default_rng(self.seed)
        self._history: deque[Measurement] = deque()

    def _perturb(self, m: Measurement) -> Measurement:
        if self.noise == 0.0:
            return m
        n = m.x.shape[0]
        rho = m.rho * (1.0 + self.noise * self._rng.standard_normal(n))
        v = m.v * (1.0 + self.noise * self._rng.standard_normal(n))
        return Measurement(m.t, m.x, rho, v, rho * v, m.q_in)

    def command(self, t: float, m: Measurement) -> float:
        self._history.append(self._perturb(m))
        # the newest sample at least `delay` old (zero-order hold); the oldest one before that
        while len(self._history) > 1 and self._history[1].t <= t - self.delay + 1e-9:
            self._history.popleft()
        seen = self._history[0]
        return self.inner.command(t, seen)


class Quantized:
    def __init__(self, inner, step: float):
        if not (step > 0.0 and math.isfinite(step)):
            raise ValueError(f"quantization step must be positive (veh/s), got {step!r}")
        self.inner, self.step = inner, float(step)
        self.name = inner.name

    def reset(self) -> None:
        self.inner.reset()

    def command(self, t: float, m: Measurement) -> float:
        return round(self.inner.command(t, m) / self.step) * self.step
