"""Nonlinear ARZ plant: second-order MUSCL-Hancock finite volumes in conservative variables.

    rho_t + (y + rho V(rho))_x = 0,     y_t + (y (y/rho + V(rho)))_x = -y / tau,
    y = rho (v - V(rho)).

Inlet: prescribed inflow demand q_in, the speed v0 carried out of the domain by the upstream-moving
wave taken from the first cell (rho_b = q / v0). The road takes at most v0 rho_m (the boundary
density cannot exceed the jam density): demand above that supply is held in a point queue outside the
domain (``ARZState.queue``, veh), which enters as soon as the supply allows; the admitted inflow
is ``ARZState.q_in``. Outlet: prescribed outflow q(L, t) = q_out, the
Lagrangian marker y/rho taken from the last cell and the boundary density on the congested branch;
an unattainable q_out is saturated and reported. The relaxation source is integrated exactly by
Strang splitting (half step before and after the hyperbolic step), so the scheme is second order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .fd import Equilibrium, Greenshields, ThreeParameter, congested_density
from .measurement import Measurement

try:  # the compiled step is optional: the numpy step is the reference and the fallback
    from . import _arz_numba as _nb
except ImportError:  # pragma: no cover - numba absent
    _nb = None


class CFLError(ValueError):
    """The requested time step violates the CFL condition."""


class PlantBlowUp(FloatingPointError):
    """The solution left the admissible set (NaN, non-positive density)."""


@dataclass(frozen=True)
class ARZState:
    """Cell averages of rho (veh/m) and y = rho (v - V(rho)) (veh/s), time t (s).

    q_out: the outflow actually applied in the last step (veh/s); saturated: whether the commanded
    outflow had to be saturated in the last step. q_in: the inflow admitted in the last step
    (veh/s); queue: vehicles (veh) of the inlet demand waiting outside the road (supply-limited).
    """

    t: float
    rho: np.ndarray
    y: np.ndarray
    q_out: float = float("nan")
    saturated: bool = False
    q_in: float = float("nan")
    queue: float = 0.0


@dataclass(frozen=True)
class ARZPlant:
    """The nonlinear ARZ road [0, L] with nx cells.

    fd: fundamental diagram; tau: relaxation time (s); L: length (m); q_in: inflow (veh/s);
    cfl_max: largest Courant number a step may have.
    """

    fd: Greenshields | ThreeParameter
    tau: float
    L: float
    nx: int
    q_in: float
    cfl_max: float = 1.0
    backend: str = "auto"
    x: np.ndarray = field(init=False, repr=False, compare=False)
    _compiled: tuple | None = field(init=False, repr=False, compare=False)
    _work: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("tau", "L", "q_in", "cfl_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if int(self.nx) != self.nx or self.nx < 4:
            raise ValueError(f"nx must be an integer >= 4, got {self.nx!r}")
        object.__setattr__(self, "x", (np.arange(self.nx) + 0.5) * self.dx)
        if self.backend not in ("auto", "numba", "numpy"):
            raise ValueError(f"unknown backend {self.backend!r}; allowed: auto, numba, numpy")
        compiled = None
        if self.backend != "numpy" and _nb is not None:
            compiled = _nb.fd_code(self.fd)
        elif self.backend == "numba":
            raise ImportError("backend 'numba' requested but numba is not installed")
        object.__setattr__(self, "_compiled", compiled)
        object.__setattr__(self, "_work", np.empty((6, self.nx)))

    @property
    def dx(self) -> float:
        return self.L / self.nx

    def with_inflow(self, q_in: float) -> "ARZPlant":
        return replace(self, q_in=q_in)

    # ---- states -------------------------------------------------------------------------
    def state_from_fields(self, rho: np.ndarray, v: np.ndarray, t: float = 0.0) -> ARZState:
        rho = np.asarray(rho, dtype=float).copy()
        v = np.asarray(v, dtype=float)
        if rho.shape != (self.nx,) or v.shape != (self.nx,):
            raise ValueError(f"fields must have shape ({self.nx},), got {rho.shape} and {v.shape}")
        _check_admissible(rho, t, self.fd.rho_m)
        return ARZState(t, rho, rho * (v - self.fd.V(rho)))

    def equilibrium_state(self, eq: Equilibrium) -> ARZState:
        return self.state_from_fields(np.full(self.nx, eq.rho_star), np.full(self.nx, eq.v_star))

    def speed(self, state: ARZState) -> np.ndarray:
        return state.y / state.rho + self.fd.V(state.rho)

    def fields(self, state: ARZState) -> tuple[np.ndarray, np.ndarray]:
        """(rho, v) on cell centres."""
        return state.rho, self.speed(state)

    def measure(self, state: ARZState) -> Measurement:
        v = self.speed(state)
        return Measurement(state.t, self.x, state.rho, v, state.rho * v, self.q_in)

    def mass(self, state: ARZState) -> float:
        """Vehicles on the road (veh)."""
        return float(state.rho.sum() * self.dx)

    def max_speed(self, state: ARZState) -> float:
        """Largest characteristic speed |v|, |v + rho V'(rho)| (m/s)."""
        if self._compiled is not None:
            return float(_nb.max_speed(state.rho, state.y, *self._compiled))
        v = self.speed(state)
        lam = v + state.rho * self.fd.dV(state.rho)
        return float(max(np.abs(v).max(), np.abs(lam).max()))

    def stable_dt(self, state: ARZState, cfl: float = 0.9) -> float:
        return cfl * self.dx / self.max_speed(state)

    # ---- time stepping --------------------------------------------------------------------
    def step(self, state: ARZState, q_out: float, dt: float, q_in: float | None = None) -> ARZState:
        """One MUSCL-Hancock step of length dt (s) with commanded outflow q_out (veh/s) and, when
        given, a commanded inflow demand q_in (veh/s; default the plant's q_in: an inlet actuator).

        Raises CFLError if dt exceeds the CFL limit, PlantBlowUp on NaN or non-positive density.
        """
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"time step must be positive, got dt = {dt!r}")
        if not math.isfinite(q_out):
            raise ValueError(f"commanded outflow must be finite, got q_out = {q_out!r}")
        if q_in is not None and not (math.isfinite(q_in) and q_in >= 0):
            raise ValueError(f"commanded inflow must be finite and >= 0, got q_in = {q_in!r}")
        return self._step(state, q_out, dt, self.max_speed(state), q_in)

    def _step(self, state: ARZState, q_out: float, dt: float, smax: float, q_in: float | None = None) -> ARZState:
        """step() with the largest characteristic speed of `state` already known."""
        courant = dt * smax / self.dx
        if not math.isfinite(courant):
            _check_admissible(state.rho, state.t, self.fd.rho_m)
            raise PlantBlowUp(f"ARZ state has non-finite speeds at t = {state.t:.4g} s")
        if courant > self.cfl_max:
            raise CFLError(
                f"CFL violation: dt = {dt:.4g} s gives Courant number {courant:.3f} > "
                f"{self.cfl_max} at dx = {self.dx:.4g} m; use dt <= {self.cfl_max * dt / courant:.4g} s")
        q_dem = self.q_in if q_in is None else float(q_in)
        if self._compiled is not None:
            return self._step_compiled(state, q_out, dt, q_dem)
        return self._step_numpy(state, q_out, dt, q_dem)

    def _admitted_inflow(self, state: ARZState, v0: float, dt: float, q_in: float) -> float:
        """Inflow admitted in a step (veh/s), v0 the inlet speed carried from the domain: the demand
        q_in up to v0 rho_m (the boundary density q/v0 at most the jam density); with vehicles queued
        outside, their discharge state.queue / dt on top, up to the larger of that and the first cell's
        equilibrium supply (``_arz_numba.eq_supply``: Q at the density whose equilibrium speed is v0, or
        the capacity on the free side)."""
        fd = self.fd
        q_adm = min(q_in, v0 * fd.rho_m)
        if state.queue > 0.0:
            q_adm = min(q_in + state.queue / dt, max(q_adm, _equilibrium_supply(fd, v0)))
        return q_adm

    @staticmethod
    def _queue_after(state: ARZState, q_in: float, q_adm: float, dt: float) -> float:
        return max(state.queue + (q_in - q_adm) * dt, 0.0)

    def _step_compiled(self, state: ARZState, q_out: float, dt: float, q_in: float) -> ARZState:
        status, rho, y, q_att, q_adm = _nb.full_step(state.rho, state.y, dt, self.dx, self.tau, q_in,
                                                     state.queue / dt, q_out, *self._compiled, self._work)
        if status == 1:
            raise PlantBlowUp(f"non-positive reconstructed density at t = {state.t:.4g} s")
        if status == 2:
            raise PlantBlowUp(f"non-positive speed at the inlet at t = {state.t:.4g} s")
        if status == 3:
            _check_admissible(rho, state.t + dt, self.fd.rho_m)
        return ARZState(state.t + dt, rho, y, q_att, abs(q_att - q_out) > 1e-12 * max(1.0, abs(q_out)),
                        q_adm, self._queue_after(state, q_in, q_adm, dt))

    def _step_numpy(self, state: ARZState, q_out: float, dt: float, q_in: float) -> ARZState:
        fd = self.fd
        rho, y = state.rho, state.y
        decay = math.exp(-0.5 * dt / self.tau)
        y = y * decay
        lam = dt / self.dx
        # limited slopes (van Leer), one-sided in the boundary cells
        sr, sy = _slopes(rho), _slopes(y)
        rl, rr = rho - 0.5 * sr, rho + 0.5 * sr
        yl, yr = y - 0.5 * sy, y + 0.5 * sy
        if rl.min() <= 0.0 or rr.min() <= 0.0:
            raise PlantBlowUp(f"non-positive reconstructed density at t = {state.t:.4g} s")
        # Hancock predictor: half step with the in-cell flux difference
        vl = yl / rl + fd.V(rl)
        vr = yr / rr + fd.V(rr)
        dfr = rr * vr - rl * vl
        dfy = yr * vr - yl * vl
        rl = rl - 0.5 * lam * dfr
        rr = rr - 0.5 * lam * dfr
        yl = yl - 0.5 * lam * dfy
        yr = yr - 0.5 * lam * dfy
        if rl.min() <= 0.0 or rr.min() <= 0.0:
            raise PlantBlowUp(f"non-positive reconstructed density at t = {state.t:.4g} s")
        vl = yl / rl + fd.V(rl)
        vr = yr / rr + fd.V(rr)
        # interior faces: HLL between right face of cell i and left face of cell i+1
        fr_flux = np.empty(self.nx + 1)
        fy_flux = np.empty(self.nx + 1)
        rL, yL, vL = rr[:-1], yr[:-1], vr[:-1]
        rR, yR, vR = rl[1:], yl[1:], vl[1:]
        sL = np.minimum(np.minimum(vL + rL * fd.dV(rL), vR + rR * fd.dV(rR)), 0.0)
        sR = np.maximum(np.maximum(vL, vR), 0.0)
        inv = 1.0 / (sR - sL)
        fr_flux[1:-1] = (sR * rL * vL - sL * rR * vR + sL * sR * (rR - rL)) * inv
        fy_flux[1:-1] = (sR * yL * vL - sL * yR * vR + sL * sR * (yR - yL)) * inv
        # inlet: prescribed inflow, speed from the domain
        v0 = float(vl[0])
        if v0 <= 0.0:
            raise PlantBlowUp(f"non-positive speed at the inlet at t = {state.t:.4g} s")
        q_adm = self._admitted_inflow(state, v0, dt, q_in)
        rho_b = q_adm / v0
        fr_flux[0] = q_adm
        fy_flux[0] = q_adm * (v0 - float(fd.V(rho_b)))
        # outlet: prescribed outflow, Lagrangian marker from the domain
        w_out = float(yr[-1] / rr[-1])
        _, q_att = congested_density(fd, w_out, q_out)
        fr_flux[-1] = q_att
        fy_flux[-1] = q_att * w_out
        rho = rho - lam * (fr_flux[1:] - fr_flux[:-1])
        y = (y - lam * (fy_flux[1:] - fy_flux[:-1])) * decay
        _check_admissible(rho, state.t + dt, fd.rho_m)
        return ARZState(state.t + dt, rho, y, q_att, abs(q_att - q_out) > 1e-12 * max(1.0, abs(q_out)),
                        q_adm, self._queue_after(state, q_in, q_adm, dt))

    def advance(self, state: ARZState, q_out: float, dt: float, cfl: float = 0.9,
                q_in: float | None = None) -> ARZState:
        """Advance by dt with as many equal CFL-safe substeps as needed (same q_out, and q_in when given).

        The substeps are planned from the state's largest characteristic speed at the start, at Courant
        number cfl. Should the speeds grow within dt so far that the next substep would exceed
        ``cfl_max`` (a long control period on a strongly perturbed state), the rest of dt is planned
        anew from the current state, in equal substeps again; otherwise the substeps are those planned."""
        if not (dt > 0 and math.isfinite(dt) and math.isfinite(q_out)) or (
                q_in is not None and not (math.isfinite(q_in) and q_in >= 0)):
            return self.step(state, q_out, dt, q_in)  # raises the clear error
        smax = self.max_speed(state)
        n = max(1, math.ceil(dt * smax / (cfl * self.dx))) if math.isfinite(smax) else 1
        h = dt / n
        mass_out = 0.0
        mass_in = 0.0
        sat = False
        steps, done, first = n, 0, True  # substeps of the current plan, of them taken
        while done < steps:
            s = smax if first else self.max_speed(state)
            if not first and math.isfinite(s) and h * s > self.cfl_max * self.dx:  # re-plan the rest of dt
                left = (steps - done) * h
                steps, done = max(1, math.ceil(left * s / (cfl * self.dx))), 0
                h = left / steps
            first = False
            state = self._step(state, q_out, h, s, q_in)
            mass_out += state.q_out * h
            mass_in += state.q_in * h
            sat = sat or state.saturated
            done += 1
        if n > 1:
            state = ARZState(state.t, state.rho, state.y, mass_out / dt, sat, mass_in / dt, state.queue)
        return state


def _slopes(u: np.ndarray) -> np.ndarray:
    d = np.diff(u)
    a, b = d[:-1], d[1:]
    ab = a * b
    s = np.empty_like(u)
    s[1:-1] = np.where(ab > 0.0, 2.0 * ab / np.where(ab > 0.0, a + b, 1.0), 0.0)
    s[0] = d[0]
    s[-1] = d[-1]
    return s


def _equilibrium_supply(fd, v0: float) -> float:
    """Numpy twin of ``_arz_numba.eq_supply`` (same bisections)."""
    a, b = 0.0, fd.rho_m
    for _ in range(80):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if float(fd.V(max(mid, 1e-12))) > v0 else (a, mid)
    rho_e = 0.5 * (a + b)
    if float(fd.dQ(rho_e)) <= 0.0:
        return rho_e * float(fd.V(rho_e))
    a, b = 0.0, fd.rho_m
    for _ in range(80):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if float(fd.dQ(mid)) > 0.0 else (a, mid)
    rc = 0.5 * (a + b)
    return rc * float(fd.V(rc))


RHO_M_TOL = 1e-2  # densities more than 1 % above rho_m are inadmissible (overshoot at a jam front: 0.14 % measured)


def _check_admissible(rho: np.ndarray, t: float, rho_m: float | None = None) -> None:
    m = rho.min()
    if not (m > 0.0):  # catches NaN too
        bad = int(np.argmin(np.nan_to_num(rho, nan=-np.inf)))
        raise PlantBlowUp(
            f"ARZ solution left the admissible set at t = {t:.4g} s: density {float(rho[bad])!r} veh/m in cell {bad}")
    if rho_m is not None and rho.max() > rho_m * (1.0 + RHO_M_TOL):
        bad = int(np.argmax(rho))
        raise PlantBlowUp(
            f"ARZ solution left the admissible set at t = {t:.4g} s: density {float(rho[bad]) * 1e3:.1f} veh/km in "
            f"cell {bad} above the jam density rho_m = {rho_m * 1e3:.1f} veh/km")
