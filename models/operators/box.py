"""The parameter box an operator is trained on, and the refusal of parameters outside it.

numpy only (no torch), so controllers can check a box before loading a network.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

PARAM_NAMES = ("lambda1", "lambda2", "tau")


class OutOfBoxError(ValueError):
    """A parameter value lies outside an operator's training box."""


@dataclass(frozen=True)
class ParameterBox:
    """Closed box of kernel parameters: lambda1, lambda2 (m/s), tau (s); road length L (m) fixed."""

    lambda1: tuple[float, float] = (3.0, 20.0)
    lambda2: tuple[float, float] = (3.0, 25.0)
    tau: tuple[float, float] = (20.0, 120.0)
    L: float = 500.0

    def __post_init__(self) -> None:
        for nm in PARAM_NAMES:
            lo, hi = getattr(self, nm)
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise ValueError(f"box range {nm} must satisfy 0 < lo <= hi, got ({lo}, {hi})")
            object.__setattr__(self, nm, (float(lo), float(hi)))
        if not (math.isfinite(self.L) and self.L > 0):
            raise ValueError(f"box L must be positive, got {self.L!r}")

    @property
    def lo(self) -> np.ndarray:
        return np.array([getattr(self, n)[0] for n in PARAM_NAMES])

    @property
    def hi(self) -> np.ndarray:
        return np.array([getattr(self, n)[1] for n in PARAM_NAMES])

    def violations(self, lambda1: float, lambda2: float, tau: float, L: float | None = None,
                   rtol: float = 1e-9) -> list[str]:
        """Human-readable list of the coordinates outside the box (empty if inside)."""
        out = []
        for nm, val in zip(PARAM_NAMES, (lambda1, lambda2, tau)):
            lo, hi = getattr(self, nm)
            if not (lo * (1 - rtol) <= val <= hi * (1 + rtol)):
                out.append(f"{nm} = {val:.6g} outside [{lo:.6g}, {hi:.6g}]")
        if L is not None and abs(L - self.L) > rtol * self.L:
            out.append(f"L = {L:.6g} m differs from the training length {self.L:.6g} m")
        return out

    def contains(self, lambda1: float, lambda2: float, tau: float, L: float | None = None) -> bool:
        return not self.violations(lambda1, lambda2, tau, L)

    def check(self, lambda1: float, lambda2: float, tau: float, L: float | None = None,
              what: str = "operator") -> None:
        v = self.violations(lambda1, lambda2, tau, L)
        if v:
            raise OutOfBoxError(
                f"parameters outside the {what}'s training box: {'; '.join(v)}. "
                "Use exact kernels (cosim pde --operator-fallback exact; Python: fallback=True) or retrain on a larger box.")

    def expanded(self, factor: float) -> "ParameterBox":
        """The box widened by `factor` >= 1 on a log scale: lo / factor, hi * factor (L unchanged)."""
        if not (math.isfinite(factor) and factor >= 1.0):
            raise ValueError(f"box expansion factor must be >= 1, got {factor!r}")
        return ParameterBox(*((lo / factor, hi * factor) for lo, hi in zip(self.lo, self.hi)), L=self.L)

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "ParameterBox":
        return cls(tuple(d["lambda1"]), tuple(d["lambda2"]), tuple(d["tau"]), float(d["L"]))


PAPER_BOX = ParameterBox()


KERNEL_BOX = ParameterBox(lambda1=(2.0, 20.0), lambda2=(1.5, 25.0), tau=(8.0, 120.0), L=500.0)
"""The kernel operators' box (NO- and PINO-kernels): every design point the project ships or produces,
with margin (docs/operators.md, "Design points"): the PDE presets, the SUMO segment's design model after
the length scaling to L = 500 m (tau / 2 for a 1000 m road) and the I-80 calibrations (lambda2 down to
about 2 m/s). At the low corner Kw decays in s by exp(-L/(tau lambda1)) = exp(-31.25) = 2.7e-14 over
the road: still a positive float64, so log|S| stays defined."""
