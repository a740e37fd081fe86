"""Fundamental diagrams and congested equilibria of the ARZ model.

Units: density rho in veh/m, speed in m/s, flow in veh/s, lengths in m, times in s.
Every diagram provides the equilibrium speed V(rho), the flow Q(rho) = rho V(rho) and
their derivatives, vectorized over numpy arrays and exact for Python floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol, Union

import numpy as np

ArrayLike = Union[float, np.ndarray]

KMH = 1.0 / 3.6  # m/s per km/h
PER_KM = 1e-3  # veh/m per veh/km
PER_HOUR = 1.0 / 3600.0  # veh/s per veh/h


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


class FundamentalDiagram(Protocol):
    """What the plants, kernels and controllers need of a fundamental diagram."""

    rho_m: float

    def V(self, rho: ArrayLike) -> ArrayLike: ...
    def dV(self, rho: ArrayLike) -> ArrayLike: ...
    def Q(self, rho: ArrayLike) -> ArrayLike: ...
    def dQ(self, rho: ArrayLike) -> ArrayLike: ...
    @property
    def rho_c(self) -> float: ...
    def to_dict(self) -> dict: ...


@dataclass(frozen=True)
class Greenshields:
    """Greenshields-type diagram V(rho) = v_f (1 - (rho/rho_m)^gamma).

    v_f: free-flow speed (m/s); rho_m: jam density (veh/m); gamma: exponent (> 0).
    """

    v_f: float
    rho_m: float
    gamma: float = 1.0

    def __post_init__(self) -> None:
        _positive("v_f", self.v_f)
        _positive("rho_m", self.rho_m)
        _positive("gamma", self.gamma)

    def V(self, rho: ArrayLike) -> ArrayLike:
        return self.v_f * (1.0 - (rho / self.rho_m) ** self.gamma)

    def dV(self, rho: ArrayLike) -> ArrayLike:
        g = self.gamma
        return -self.v_f * g / self.rho_m * (rho / self.rho_m) ** (g - 1.0)

    def Q(self, rho: ArrayLike) -> ArrayLike:
        return rho * self.V(rho)

    def dQ(self, rho: ArrayLike) -> ArrayLike:
        return self.V(rho) + rho * self.dV(rho)

    @property
    def rho_c(self) -> float:
        """Critical density (veh/m), where Q'(rho_c) = 0."""
        return self.rho_m * (1.0 + self.gamma) ** (-1.0 / self.gamma)

    def to_dict(self) -> dict:
        return {"kind": "greenshields", "v_f": self.v_f, "rho_m": self.rho_m, "gamma": self.gamma}


@dataclass(frozen=True)
class ThreeParameter:
    """Three-parameter flow-density diagram (Fan, Herty, Seibold 2013 family).

    Q(rho) = zeta (a + (b - a) rho/rho_m - sqrt(1 + kappa^2 (rho/rho_m - p)^2)),
    a = sqrt(1 + kappa^2 p^2), b = sqrt(1 + kappa^2 (1 - p)^2); V = Q / rho.

    zeta: flow scale (veh/s); kappa: curvature (-); p: position of the peak (0 < p < 1);
    rho_m: jam density (veh/m).
    """

    zeta: float
    kappa: float
    p: float
    rho_m: float
    _a: float = field(init=False, repr=False, compare=False)
    _b: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _positive("zeta", self.zeta)
        _positive("kappa", self.kappa)
        _positive("rho_m", self.rho_m)
        if not (0.0 < self.p < 1.0):
            raise ValueError(f"p must lie in (0, 1), got {self.p!r}")
        object.__setattr__(self, "_a", math.sqrt(1.0 + (self.kappa * self.p) ** 2))
        object.__setattr__(self, "_b", math.sqrt(1.0 + (self.kappa * (1.0 - self.p)) ** 2))

    @classmethod
    def from_units(cls, zeta_veh_h: float, kappa: float, p: float, rho_m_veh_km: float):
        """Build from the units of the literature (zeta in veh/h, rho_m in veh/km)."""
        return cls(zeta_veh_h * PER_HOUR, kappa, p, rho_m_veh_km * PER_KM)

    def _root(self, rho: ArrayLike) -> ArrayLike:
        d = rho / self.rho_m - self.p
        return np.sqrt(1.0 + self.kappa**2 * d * d) if isinstance(d, np.ndarray) else math.sqrt(
            1.0 + self.kappa**2 * d * d
        )

    def Q(self, rho: ArrayLike) -> ArrayLike:
        return self.zeta * (self._a + (self._b - self._a) * rho / self.rho_m - self._root(rho))

    def dQ(self, rho: ArrayLike) -> ArrayLike:
        d = rho / self.rho_m - self.p
        return self.zeta / self.rho_m * ((self._b - self._a) - self.kappa**2 * d / self._root(rho))

    def d2Q(self, rho: ArrayLike) -> ArrayLike:
        k2 = self.kappa**2
        return -self.zeta * k2 / (self.rho_m**2 * self._root(rho) ** 3)

    def V(self, rho: ArrayLike) -> ArrayLike:
        rho_safe = np.maximum(rho, 1e-12) if isinstance(rho, np.ndarray) else max(rho, 1e-12)
        return self.Q(rho_safe) / rho_safe

    def dV(self, rho: ArrayLike) -> ArrayLike:
        rho_safe = np.maximum(rho, 1e-12) if isinstance(rho, np.ndarray) else max(rho, 1e-12)
        return (self.dQ(rho_safe) * rho_safe - self.Q(rho_safe)) / rho_safe**2

    @property
    def v_f(self) -> float:
        """Free-flow speed V(0) = Q'(0) (m/s)."""
        return self.dQ(0.0)

    @property
    def rho_c(self) -> float:
        s = (self._b - self._a) / self.kappa
        return self.rho_m * (self.p + s / math.sqrt(1.0 - s * s) / self.kappa)

    def to_dict(self) -> dict:
        return {"kind": "three-parameter", "zeta": self.zeta, "kappa": self.kappa, "p": self.p,
                "rho_m": self.rho_m}


def fd_from_dict(d: dict) -> Greenshields | ThreeParameter:
    kind = d.get("kind")
    if kind == "greenshields":
        return Greenshields(float(d["v_f"]), float(d["rho_m"]), float(d.get("gamma", 1.0)))
    if kind == "three-parameter":
        return ThreeParameter(float(d["zeta"]), float(d["kappa"]), float(d["p"]), float(d["rho_m"]))
    raise ValueError(f"unknown fundamental diagram kind {kind!r}; allowed: greenshields, three-parameter")


def congested_density(fd: FundamentalDiagram, w: float, q: float) -> tuple[float, float]:
    """Density on the congested branch with rho (w + V(rho)) = q.

    w = v - V(rho) is the Lagrangian marker carried by vehicles. Returns (rho, q_attained):
    q is saturated to [0, max flow] when it cannot be attained, and the density at the saturated
    flow is returned.
    """
    rho_m = fd.rho_m
    # g(rho) = rho w + Q(rho) is concave; its maximizer on [0, rho_top] splits the branches.
    if isinstance(fd, Greenshields) and fd.gamma == 1.0:
        a = fd.v_f / rho_m
        rho_peak = (w + fd.v_f) / (2.0 * a)
        g_peak = a * rho_peak * rho_peak
        if rho_peak <= 0.0:
            return rho_m, 0.0
        if q >= g_peak:
            return rho_peak, g_peak
        qq = max(q, 0.0)
        disc = (w + fd.v_f) ** 2 - 4.0 * a * qq
        return ((w + fd.v_f) + math.sqrt(max(disc, 0.0))) / (2.0 * a), qq
    return _congested_density_generic(fd, w, q)


def _congested_density_generic(fd: FundamentalDiagram, w: float, q: float) -> tuple[float, float]:
    rho_m = fd.rho_m
    g = lambda r: r * w + float(fd.Q(r))  # noqa: E731
    dg = lambda r: w + float(fd.dQ(r))  # noqa: E731
    lo, hi = 1e-9 * rho_m, 2.0 * rho_m
    # Maximizer of g: dg decreasing (Q strictly concave).
    if dg(lo) <= 0.0:
        rho_peak = lo
    else:
        a, b = lo, hi
        while dg(b) > 0.0 and b < 64 * rho_m:
            b *= 2.0
        for _ in range(80):
            mid = 0.5 * (a + b)
            if dg(mid) > 0.0:
                a = mid
            else:
                b = mid
        rho_peak = 0.5 * (a + b)
    g_peak = g(rho_peak)
    if q >= g_peak:
        return rho_peak, g_peak
    qq = max(q, 0.0)
    # g decreases from g_peak on [rho_peak, ...]: find the root of g - qq there by bisection+secant.
    a, b = rho_peak, max(rho_peak * 1.5, rho_m)
    while g(b) > qq and b < 64 * rho_m:
        b *= 2.0
    fa, fb = g_peak - qq, g(b) - qq
    for _ in range(100):
        mid = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not (a < mid < b):
            mid = 0.5 * (a + b)
        fm = g(mid) - qq
        if abs(fm) <= 1e-15 * max(qq, 1e-12) or b - a < 1e-15 * rho_m:
            return mid, qq
        if fm > 0.0:
            a, fa = mid, fm
        else:
            b, fb = mid, fm
    return 0.5 * (a + b), qq


@dataclass(frozen=True)
class Equilibrium:
    """A congested equilibrium (rho*, v* = V(rho*), q* = rho* v*) of a fundamental diagram.

    Refuses a free-flow (rho* <= rho_c) or infeasible (rho* >= rho_m) density.
    """

    fd: Greenshields | ThreeParameter
    rho_star: float

    def __post_init__(self) -> None:
        _positive("rho_star", self.rho_star)
        rc = self.fd.rho_c
        if self.rho_star <= rc:
            raise ValueError(
                f"rho* = {self.rho_star * 1e3:.4g} veh/km is free flow: a congested equilibrium needs "
                f"rho_c = {rc * 1e3:.4g} < rho* < rho_m = {self.fd.rho_m * 1e3:.4g} veh/km")
        if self.rho_star >= self.fd.rho_m:
            raise ValueError(
                f"rho* = {self.rho_star * 1e3:.4g} veh/km is infeasible: it must be below "
                f"rho_m = {self.fd.rho_m * 1e3:.4g} veh/km")
        if self.v_star <= 0.0:
            raise ValueError(f"equilibrium speed v* = {self.v_star} m/s must be positive")

    @classmethod
    def from_demand(cls, fd: Greenshields | ThreeParameter, q_star: float) -> "Equilibrium":
        """Congested equilibrium carrying the demand q* (veh/s)."""
        _positive("q_star", q_star)
        rc = fd.rho_c
        qmax = float(fd.Q(rc))
        if q_star >= qmax:
            raise ValueError(
                f"demand q* = {q_star * 3600:.5g} veh/h exceeds the capacity "
                f"{qmax * 3600:.5g} veh/h of the fundamental diagram: no congested equilibrium")
        rho, _ = _congested_density_generic(fd, 0.0, q_star)
        return cls(fd, rho)

    @property
    def v_star(self) -> float:
        return float(self.fd.V(self.rho_star))

    @property
    def q_star(self) -> float:
        return self.rho_star * self.v_star

    @property
    def dV_star(self) -> float:
        """V'(rho*) (m^2/s per veh)."""
        return float(self.fd.dV(self.rho_star))

    @property
    def lambda1(self) -> float:
        """Density-wave speed v* (m/s, downstream)."""
        return self.v_star

    @property
    def lambda2(self) -> float:
        """Speed-wave speed -rho* V'(rho*) - v* = -Q'(rho*) (m/s; waves travel upstream)."""
        return -self.rho_star * self.dV_star - self.v_star

    def to_dict(self) -> dict:
        return {"fd": self.fd.to_dict(), "rho_star": self.rho_star, "v_star": self.v_star,
                "q_star": self.q_star, "lambda1": self.lambda1, "lambda2": self.lambda2}


@dataclass(frozen=True)
class DesignModel:
    """Everything a controller is designed from: equilibrium, relaxation time tau (s), length L (m)."""

    eq: Equilibrium
    tau: float
    L: float

    def __post_init__(self) -> None:
        _positive("tau", self.tau)
        _positive("L", self.L)

    @property
    def lambda1(self) -> float:
        return self.eq.lambda1

    @property
    def lambda2(self) -> float:
        return self.eq.lambda2

    @property
    def t_F(self) -> float:
        """Finite convergence time of exact backstepping on the linearized plant (s)."""
        return self.L / self.lambda1 + self.L / self.lambda2

    @property
    def kappa_L(self) -> float:
        """Outlet reflection coefficient exp(-L / (tau v*))."""
        return math.exp(-self.L / (self.tau * self.eq.v_star))

    @property
    def r(self) -> float:
        """Inlet reflection coefficient lambda2 / v*  (w(0) = -r z(0))."""
        return self.lambda2 / self.eq.v_star

    def c(self, x: ArrayLike) -> ArrayLike:
        """Coupling coefficient c(x) = -(1/tau) exp(-x / (tau v*)) (1/s)."""
        return -np.exp(-np.asarray(x) / (self.tau * self.eq.v_star)) / self.tau

    def to_dict(self) -> dict:
        return {"equilibrium": self.eq.to_dict(), "tau": self.tau, "L": self.L,
                "t_F": self.t_F, "kappa_L": self.kappa_L}
