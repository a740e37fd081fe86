"""Inlet actuation and the two-sided backstepping design (docs/theory.md, "Inlet actuation").

An actuator at x = 0 (a variable speed limit on the approach) sets the inflow deviation
U0(t) = q~(0, t); in Riemann coordinates the inlet condition becomes

    w(0, t) = -r z(0, t) + U0(t),        r = lambda2 / v*.

Inlet law (``InletLaw``): U0 = r z(0, t) cancels the reflection at the inlet, w(0, t) = 0. The w
equation has no coupling term, so w is gone after L / lambda1 whatever happens downstream.

Inlet alone (``VSLBackstepping``, outlet held at q*): the outlet reflects z(L) = -(lambda1/lambda2)
kappa_L w(L), which vanishes once w has; z is then a pure transport with a source c(x) w that has
vanished too, so the state is at rest after L/lambda1 + L/lambda2, the minimum time of a one-sided
design. The backstepping transformation of this side is the identity (no kernel is needed: the
actuated equation has no in-domain coupling).

Two-sided (``TwoSidedBackstepping``): U0 as above and, at the outlet, the Volterra transformation
beta = z - int_0^x Kw(x, s) w(s) ds - int_0^x Kv(x, s) z(s) ds with beta(L, t) = 0. The kernel
equations are those of the outlet design with the inlet coupling q_bc = 0 (w(0) = 0):

    lambda2 Kw_x - lambda1 Kw_s = c(s) Kv,   Kv_x + Kv_s = 0,
    Kw(x, x) = -c(x) / (lambda1 + lambda2),  Kv(x, 0) = 0,

so Kv = 0 and Kw is constant along the characteristics s + (lambda1/lambda2) x = const; for uniform
coefficients

    Kw(x, s) = exp(-xi / (tau v*)) / (tau (lambda1 + lambda2)),  xi = (lambda1 x + lambda2 s) / (lambda1 + lambda2).

beta is then a pure transport to the left with beta(L) = 0 (gone after L / lambda2) and w is gone after
L / lambda1: the state is at rest after max(L/lambda1, L/lambda2). Spatially varying coefficients use
``models.kernels.solve_kernels`` with q_bc = 0.

Controllers with an inlet actuator return a mapping {"inlet": q_in, "outlet": q_out} (veh/s) from
``command``; the closed loop applies the inlet's limits and hold time.
"""

from __future__ import annotations

import numpy as np

from .control import Backstepping, z_at_inlet
from .fd import DesignModel
from .kernels import Kernels, solve_kernels
from .measurement import Measurement
from .riemann import RiemannCoordinates

ACTUATORS = ("outlet", "inlet")


def closed_form_two_sided(model: DesignModel, N: int) -> Kernels:
    """Exact two-sided outlet kernels (Kv = 0) of the uniform case on the (N+1) x (N+1) grid."""
    g = np.linspace(0.0, model.L, N + 1)
    X, S = np.meshgrid(g, g, indexing="ij")
    lower = S <= X + 1e-12 * model.L
    l1, l2 = model.lambda1, model.lambda2
    xi = (l1 * X + l2 * S) / (l1 + l2)
    Kw = np.where(lower, np.exp(-xi / (model.tau * model.eq.v_star)) / (model.tau * (l1 + l2)), np.nan)
    Kv = np.where(lower, 0.0, np.nan)
    return Kernels(model.L, Kw, Kv)


def numerical_two_sided(model: DesignModel, N: int = 100) -> Kernels:
    """Two-sided kernels from the general solver (inlet coupling q_bc = 0)."""
    return solve_kernels(model.L, N, model.lambda1, model.lambda2, model.c, 0.0)


def convergence_times(model: DesignModel) -> dict:
    """Theoretical finite convergence times (s) of the linearized loop: one-sided (outlet or inlet
    alone) L/lambda1 + L/lambda2, two-sided max(L/lambda1, L/lambda2)."""
    a, b = model.L / model.lambda1, model.L / model.lambda2
    return {"one_sided_s": a + b, "two_sided_s": max(a, b)}


class InletLaw:
    """Inflow command q_in = q* + r z(0, t), z(0) = -(v*/V'(rho*)) v~(0) extrapolated to x = 0:
    w(0, t) = 0."""

    def __init__(self, model: DesignModel):
        self.model = model
        self._b = RiemannCoordinates.of(model).b
        self._r = model.r

    def command(self, m: Measurement) -> float:
        eq = self.model.eq
        return eq.q_star + self._r * z_at_inlet(m.x, m.v - eq.v_star, self._b)


class VSLBackstepping:
    """Inlet actuation alone: q_in from the inlet law, the outlet passes q*."""

    name = "vsl-backstepping"
    actuators = ("inlet",)

    def __init__(self, model: DesignModel):
        self.model = model
        self._inlet = InletLaw(model)

    def command(self, t: float, m: Measurement) -> dict:
        return {"inlet": self._inlet.command(m), "outlet": self.model.eq.q_star}

    def reset(self) -> None:
        pass


class TwoSidedBackstepping:
    """Inlet law plus the outlet backstepping law with the two-sided kernels (closed form or
    numerical): the linearized loop is at rest after max(L/lambda1, L/lambda2)."""

    actuators = ("inlet", "outlet")

    def __init__(self, model: DesignModel, kernels: str = "closed-form", N: int = 200, name: str | None = None):
        if kernels == "closed-form":
            k = closed_form_two_sided(model, N)
        elif kernels == "numerical":
            k = numerical_two_sided(model, N)
        else:
            raise ValueError(f"unknown kernel source {kernels!r}; allowed: closed-form, numerical")
        self.model = model
        self.name = name or ("two-sided-backstepping" if kernels == "closed-form" else "two-sided-backstepping-numerical")
        self._outlet = Backstepping(model, k, name=self.name)
        self._inlet = InletLaw(model)

    def command(self, t: float, m: Measurement) -> dict:
        return {"inlet": self._inlet.command(m), "outlet": self._outlet.command(t, m)}

    def reset(self) -> None:
        self._outlet.reset()
