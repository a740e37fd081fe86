"""Linearized ARZ plant in Riemann coordinates (w, z) (docs/theory.md, section 2).

    w_t + lambda1 w_x = 0,                 w(0, t) = -r z(0, t)
    z_t - lambda2 z_x = c(x) w,            z(L, t) from the commanded outflow

with w = exp(x/(tau v*)) (q~ - (rho* + v*/V'(rho*)) v~) and z = -(v*/V'(rho*)) v~. The outlet
relation q~(L) = kappa_L w(L) + (lambda2/lambda1) z(L) turns a commanded outflow q_out into
z(L) = (lambda1/lambda2) (q_out - q* - kappa_L w(L)). Transport is second-order upwind
(MUSCL-Hancock with a van Leer limiter, exact for constant speed at Courant number 1) and the
coupling term is Strang-split, so the scheme is second order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .arz import CFLError, _slopes
from .fd import DesignModel
from .measurement import Measurement
from .riemann import RiemannCoordinates


@dataclass(frozen=True)
class LinearState:
    t: float
    w: np.ndarray
    z: np.ndarray
    q_out: float = float("nan")
    saturated: bool = False


@dataclass(frozen=True)
class LinearPlant:
    """The linearized ARZ road of a design model, nx cells."""

    model: DesignModel
    nx: int
    cfl_max: float = 1.0
    inflow: float | None = None  # inflow q(0, t) (veh/s); None: q*
    x: np.ndarray = field(init=False, repr=False, compare=False)
    _c: np.ndarray = field(init=False, repr=False, compare=False)
    _ex: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if int(self.nx) != self.nx or self.nx < 4:
            raise ValueError(f"nx must be an integer >= 4, got {self.nx!r}")
        x = (np.arange(self.nx) + 0.5) * self.dx
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "_c", self.model.c(x))
        object.__setattr__(self, "_ex", RiemannCoordinates.of(self.model).decay(x))

    @property
    def dx(self) -> float:
        return self.model.L / self.nx

    @property
    def q_in(self) -> float:
        return self.model.eq.q_star if self.inflow is None else self.inflow

    def with_inflow(self, q_in: float) -> "LinearPlant":
        return replace(self, inflow=q_in)

    # ---- coordinates ------------------------------------------------------------------------
    def _coefs(self) -> tuple[float, float, float]:
        rc = RiemannCoordinates.of(self.model)
        return rc.rho_star, rc.a, rc.b  # q~ - a v~ = exp(-x/(tau v*)) w, z = b v~

    def state_from_fields(self, rho: np.ndarray, v: np.ndarray, t: float = 0.0) -> LinearState:
        """State from physical fields, using the linearized flow q~ = rho* v~ + v* rho~."""
        eq = self.model.eq
        rho = np.asarray(rho, dtype=float)
        v = np.asarray(v, dtype=float)
        if rho.shape != (self.nx,) or v.shape != (self.nx,):
            raise ValueError(f"fields must have shape ({self.nx},), got {rho.shape} and {v.shape}")
        rt, vt = rho - eq.rho_star, v - eq.v_star
        return self.state_from_deviations(eq.rho_star * vt + eq.v_star * rt, vt, t)

    def state_from_deviations(self, q_dev: np.ndarray, v_dev: np.ndarray, t: float = 0.0) -> LinearState:
        _, a, b = self._coefs()
        return LinearState(t, (q_dev - a * v_dev) / self._ex, b * v_dev)

    def deviations(self, state: LinearState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho~, v~, q~) on cell centres."""
        eq = self.model.eq
        _, a, b = self._coefs()
        vt = state.z / b
        qt = self._ex * state.w + a * vt
        return (qt - eq.rho_star * vt) / eq.v_star, vt, qt

    def fields(self, state: LinearState) -> tuple[np.ndarray, np.ndarray]:
        eq = self.model.eq
        rt, vt, _ = self.deviations(state)
        return eq.rho_star + rt, eq.v_star + vt

    def measure(self, state: LinearState) -> Measurement:
        eq = self.model.eq
        rt, vt, qt = self.deviations(state)
        return Measurement(state.t, self.x, eq.rho_star + rt, eq.v_star + vt, eq.q_star + qt, self.q_in)

    def equilibrium_state(self, eq=None) -> LinearState:
        return LinearState(0.0, np.zeros(self.nx), np.zeros(self.nx))

    def mass(self, state: LinearState) -> float:
        eq = self.model.eq
        return float((eq.rho_star + self.deviations(state)[0]).sum() * self.dx)

    def max_speed(self, state: LinearState | None = None) -> float:
        return max(self.model.lambda1, self.model.lambda2)

    def stable_dt(self, state: LinearState | None = None, cfl: float = 0.9) -> float:
        return cfl * self.dx / self.max_speed()

    # ---- time stepping ------------------------------------------------------------------------
    def step(self, state: LinearState, q_out: float, dt: float, q_in: float | None = None) -> LinearState:
        """One step with commanded outflow q_out and, when given, commanded inflow q_in (veh/s; default
        the plant's inflow): w(0) = (q_in - q*) - r z(0)."""
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"time step must be positive, got dt = {dt!r}")
        if not math.isfinite(q_out):
            raise ValueError(f"commanded outflow must be finite, got q_out = {q_out!r}")
        m = self.model
        l1, l2 = m.lambda1, m.lambda2
        courant = dt * max(l1, l2) / self.dx
        if courant > self.cfl_max:
            raise CFLError(
                f"CFL violation: dt = {dt:.4g} s gives Courant number {courant:.3f} > "
                f"{self.cfl_max} at dx = {self.dx:.4g} m; use dt <= {self.cfl_max * dt / courant:.4g} s")
        w, z = state.w, state.z
        z = z + 0.5 * dt * self._c * w
        n1, n2 = l1 * dt / self.dx, l2 * dt / self.dx
        sw, sz = _slopes(w), _slopes(z)
        # time-centred face values (upwind side): w moves right, z moves left
        w_face = w + 0.5 * (1.0 - n1) * sw  # at x_{i+1/2}, i = 0..nx-1
        z_face = z - 0.5 * (1.0 - n2) * sz  # at x_{i-1/2}, i = 0..nx-1
        w_L = float(w_face[-1])
        z_0 = float(z_face[0])
        z_L = (l1 / l2) * (q_out - m.eq.q_star - m.kappa_L * w_L)
        w_0 = ((self.q_in if q_in is None else q_in) - m.eq.q_star) - m.r * z_0  # q~(0) = w(0) + a v~(0), a v~ = r z
        w_new = w - n1 * (w_face - np.concatenate(([w_0], w_face[:-1])))
        z_new = z + n2 * (np.concatenate((z_face[1:], [z_L])) - z_face)
        z_new = z_new + 0.5 * dt * self._c * w_new
        if not (np.isfinite(w_new).all() and np.isfinite(z_new).all()):
            raise FloatingPointError(f"linear plant produced non-finite values at t = {state.t + dt:.4g} s")
        return LinearState(state.t + dt, w_new, z_new, q_out, False)

    def advance(self, state: LinearState, q_out: float, dt: float, cfl: float = 0.9,
                q_in: float | None = None) -> LinearState:
        n = max(1, math.ceil(dt / self.stable_dt(state, cfl)))
        for _ in range(n):
            state = self.step(state, q_out, dt / n, q_in)
        return state
