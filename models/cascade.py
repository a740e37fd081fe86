"""Speed-limit gantries along the road: a cascade of sub-segments (docs/theory.md, section 7).

Gantries at 0 = x_0 < x_1 < ... < x_{n-1} < L cut [0, L] into n sub-segments [x_i, x_{i+1}]
(x_n = L). The gantry at x_i prescribes the flow across x_i, U_i = q(x_i, t): it is the inflow of
sub-segment i and the outflow of sub-segment i-1; the gantry at x_0 is the inlet actuator, the meter
at x_n = L the outlet actuator. In the local coordinate s = x - x_i (the weight exp(s/(tau v*))
restarted at every gantry) each sub-segment is the system of section 2 on a road of length
L_i = x_{i+1} - x_i, with inlet input U_i and outlet input U_{i+1}.

Design (``CascadeBackstepping``): every gantry takes the inlet role for the sub-segment downstream,
U_i = q* + r z(x_i^+), so w = 0 at x_i^+; the meter runs the two-sided outlet law on the last
sub-segment. The sub-segment upstream of a gantry then sees the outlet relation
z(x_i^-) = z(x_i^+) - (kappa_{i-1}/r) w(x_i^-): the gantry passes the speed wave z upstream and
absorbs the density wave w. w is gone everywhere after max_i L_i/lambda1; z leaves sub-segment by
sub-segment (``cascade_times``).

Plants (``CascadePlant``): one ``LinearPlant`` or ``ARZPlant`` per sub-segment on a common cell size,
coupled by flow continuity: the flux the upstream sub-segment passes at its outlet under the gantry's
command is the inflow demand of the one downstream (on the ARZ plant what the downstream road cannot
admit waits at the gantry in that sub-segment's point queue). The plant follows the
``cosim.loop.Plant`` protocol (actuators "inlet", "gantry1", ..., "outlet").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from .arz import ARZPlant
from .control import Backstepping, z_at_inlet
from .fd import DesignModel
from .linear import LinearPlant
from .measurement import Measurement
from .two_sided import InletLaw, closed_form_two_sided


@dataclass(frozen=True)
class Cascade:
    """The gantry layout of a road: model (equilibrium, tau, the whole length L) and the interior gantry
    positions x_1 < ... < x_{n-1} (m; the inlet gantry x_0 = 0 is always there)."""

    model: DesignModel
    gantries: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        g = tuple(float(x) for x in self.gantries)
        object.__setattr__(self, "gantries", g)
        e = (0.0, *g, self.model.L)
        if not all(math.isfinite(a) for a in g) or any(b <= a for a, b in zip(e[:-1], e[1:])):
            raise ValueError(f"gantry positions must increase strictly inside (0, {self.model.L:g}) m, got {g}")

    @classmethod
    def equal(cls, model: DesignModel, n: int) -> "Cascade":
        """n sub-segments of equal length."""
        if int(n) != n or n < 1:
            raise ValueError(f"need at least one sub-segment, got n = {n!r}")
        return cls(model, tuple(model.L * i / n for i in range(1, int(n))))

    @property
    def n(self) -> int:
        return len(self.gantries) + 1

    @property
    def edges(self) -> tuple[float, ...]:
        return (0.0, *self.gantries, self.model.L)

    @property
    def lengths(self) -> tuple[float, ...]:
        e = self.edges
        return tuple(b - a for a, b in zip(e[:-1], e[1:]))

    @property
    def actuators(self) -> tuple[str, ...]:
        return ("inlet", *(f"gantry{i}" for i in range(1, self.n)), "outlet")

    def segment(self, i: int) -> DesignModel:
        """The design model of sub-segment i in its local coordinate (length L_i)."""
        return replace(self.model, L=self.lengths[i])


def cascade_times(layout: Cascade) -> dict:
    """Convergence times (s) of the linearized cascade under ``CascadeBackstepping`` (theory.md section 7).

    E_i: after it z(x_i^+) = 0 (the speed wave sub-segment i sends upstream). Last sub-segment (two-sided):
    E_{n-1} = L_{n-1}/lambda2, at rest after max(L_{n-1}/lambda1, L_{n-1}/lambda2). Upstream ones:
    E_i = max(E_{i+1}, L_i/lambda1) + L_i/lambda2, at rest after E_i. cascade_s: the whole road at rest;
    bound_s: max_i max(L_i/lambda1, L_i/lambda2), what n independent two-sided segments would need."""
    l1, l2 = layout.model.lambda1, layout.model.lambda2
    Ls = layout.lengths
    last = max(Ls[-1] / l1, Ls[-1] / l2)
    E = [Ls[-1] / l2]
    for Li in reversed(Ls[:-1]):
        E.insert(0, max(E[0], Li / l1) + Li / l2)
    rest = [*E[:-1], last]
    return {"segments_s": rest, "z_gone_s": E, "cascade_s": max(rest),
            "bound_s": max(max(Li / l1, Li / l2) for Li in Ls), "two_sided_s": max(layout.model.L / l1,
                                                                                  layout.model.L / l2)}


def equilibrium_density(fd, v: float) -> float:
    """The density whose equilibrium speed is v (m/s): V(rho) = v by bisection (V decreasing)."""
    a, b = 0.0, fd.rho_m
    for _ in range(60):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if float(fd.V(max(mid, 1e-12))) > v else (a, mid)
    return 0.5 * (a + b)


class EquilibriumInletLaw(InletLaw):
    """The inlet law's nonlinear form: the inflow q = v0 rho_e(v0) at the speed v0 extrapolated to x = 0,
    rho_e(v0) the density of equilibrium speed v0, so that vehicles enter with the equilibrium marker
    v - V(rho) = 0 (the ARZ plant's inlet density is q/v0). Linearized it is q* + r z(0)."""

    def command(self, m: Measurement) -> float:
        eq = self.model.eq
        v0 = eq.v_star + z_at_inlet(m.x, m.v - eq.v_star, 1.0)
        return v0 * equilibrium_density(eq.fd, v0)


class CascadeBackstepping:
    """Gantry i: inflow q* + r z(x_i^+) into sub-segment i (``InletLaw`` in local coordinates; gantry_law
    "equilibrium": its nonlinear form ``EquilibriumInletLaw``, for the ARZ plant); meter: the two-sided
    outlet law (``closed_form_two_sided`` kernels) on the last sub-segment. Returns
    {"inlet": U_0, "gantry1": U_1, ..., "outlet": q_out} (veh/s). n = 1 is ``TwoSidedBackstepping``."""

    def __init__(self, layout: Cascade, N: int = 200, name: str = "cascade-backstepping", gantry_law: str = "linear"):
        if gantry_law not in ("linear", "equilibrium"):
            raise ValueError(f"unknown gantry law {gantry_law!r}; allowed: linear, equilibrium")
        self.layout, self.name = layout, name
        self.actuators = layout.actuators
        law = InletLaw if gantry_law == "linear" else EquilibriumInletLaw
        self._laws = [law(layout.segment(i)) for i in range(layout.n)]
        last = layout.segment(layout.n - 1)
        self._outlet = Backstepping(last, closed_form_two_sided(last, N), name=name)
        self._slices = None

    def _split(self, m: Measurement) -> list[Measurement]:
        key = (m.x.shape[0], float(m.x[0]), float(m.x[-1]))
        if self._slices is None or self._slices[0] != key:
            self._slices = (key, segment_slices(self.layout, m.x))
        return [local(m, sl, x0) for sl, x0 in zip(self._slices[1], self.layout.edges)]

    def command(self, t: float, m: Measurement) -> dict:
        parts = self._split(m)
        u = {a: law.command(p) for a, law, p in zip(self.actuators, self._laws, parts)}
        u["outlet"] = self._outlet.command(t, parts[-1])
        return u

    def reset(self) -> None:
        self._outlet.reset()


def segment_slices(layout: Cascade, x: np.ndarray) -> list[slice]:
    """The cells (centres x, m) of each sub-segment, as slices of x."""
    cut = np.searchsorted(x, np.asarray(layout.edges[1:-1]))
    b = [0, *cut.tolist(), x.shape[0]]
    if any(hi - lo < 2 for lo, hi in zip(b[:-1], b[1:])):
        raise ValueError("every sub-segment needs at least two measured cells")
    return [slice(lo, hi) for lo, hi in zip(b[:-1], b[1:])]


def local(m: Measurement, sl: slice, x0: float) -> Measurement:
    """The measurement of the cells sl in the local coordinate x - x0."""
    return Measurement(m.t, m.x[sl] - x0, m.rho[sl], m.v[sl], m.q[sl], m.q_in)


Initial = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class CascadePlant:
    """The road with gantries as a ``cosim.loop.Plant``: one sub-plant per sub-segment ("linear":
    ``LinearPlant``, "nonlinear": ``ARZPlant``), cell size L/nx (every L_i a whole number of cells).

    initial(x) -> (rho, v, q~_linear) on the global cell centres x (as ``InitialCondition.deviations``);
    None: the equilibrium. Every actuator without a command passes q* (a gantry so held is a fixed
    meter, not an open road). step substeps all sub-plants alike at 0.9 of the smallest CFL limit and
    passes each one's attained outflow to the next as its inflow demand; it returns the mean flow
    realized at each actuator (the outlet's attained outflow, each gantry's admitted inflow)."""

    def __init__(self, layout: Cascade, plant: str = "linear", nx: int = 100, initial: Initial | None = None):
        if plant not in ("linear", "nonlinear"):
            raise ValueError(f"unknown plant {plant!r}; allowed: linear, nonlinear")
        self.layout, self.kind, self.initial = layout, plant, initial
        self.dx = layout.model.L / nx
        cells = [Li / self.dx for Li in layout.lengths]
        if any(abs(c - round(c)) > 1e-9 * c or round(c) < 4 for c in cells):
            raise ValueError(f"every sub-segment must hold a whole number (>= 4) of cells of {self.dx:g} m; "
                             f"lengths {layout.lengths} m")
        self.subs = [self._sub(i, int(round(c))) for i, c in enumerate(cells)]
        self.x = np.concatenate([x0 + p.x for x0, p in zip(layout.edges, self.subs)])
        eq = layout.model.eq
        self.actuators = layout.actuators
        self.defaults = {a: eq.q_star for a in self.actuators}
        self.equilibrium = (eq.rho_star, eq.v_star)
        self.states = None

    def _sub(self, i: int, nx: int):
        seg = self.layout.segment(i)
        if self.kind == "linear":
            return LinearPlant(seg, nx)
        return ARZPlant(seg.eq.fd, seg.tau, seg.L, nx, seg.eq.q_star)

    @property
    def t(self) -> float:
        return 0.0 if self.states is None else self.states[0].t

    def reset(self, seed: int = 0) -> None:
        eq = self.layout.model.eq
        if self.initial is None:
            rho, v = np.full(self.x.shape, eq.rho_star), np.full(self.x.shape, eq.v_star)
            q = np.zeros(self.x.shape)
        else:
            rho, v, q = self.initial(self.x)
        self.states = []
        for p, sl in zip(self.subs, segment_slices(self.layout, self.x)):
            if self.kind == "linear":
                self.states.append(p.state_from_deviations(q[sl], v[sl] - eq.v_star))
            else:
                self.states.append(p.state_from_fields(rho[sl], v[sl]))

    def measure(self) -> Measurement:
        ms = [p.measure(s) for p, s in zip(self.subs, self.states)]
        cat = lambda f: np.concatenate([getattr(m, f) for m in ms])  # noqa: E731
        return Measurement(ms[0].t, self.x, cat("rho"), cat("v"), cat("q"), ms[0].q_in)

    def stable_dt(self, cfl: float = 0.9) -> float:
        return min(p.stable_dt(s, cfl) for p, s in zip(self.subs, self.states))

    def step(self, commands: Mapping[str, float], dt: float) -> dict:
        u = [float(commands.get(a, self.defaults[a])) for a in self.actuators]
        k = max(1, math.ceil(dt / self.stable_dt(0.9)))
        h = dt / k
        flow = np.zeros(len(u))
        for _ in range(k):
            demand = u[0]
            for i, p in enumerate(self.subs):
                s = p.step(self.states[i], u[i + 1], h, q_in=demand)
                self.states[i] = s
                flow[i] += (demand if self.kind == "linear" else s.q_in) * h / dt
                demand = s.q_out
            flow[-1] += demand * h / dt
        return dict(zip(self.actuators, flow.tolist()))

    def queues(self) -> list[float]:
        """Vehicles waiting at each gantry (the inlet's included; 0 on the linear plant)."""
        return [float(getattr(s, "queue", 0.0)) for s in self.states]

    def close(self) -> None:
        pass

    def extras(self, periods_done: int, complete: bool) -> dict:
        return {}

    def meta(self, record: dict) -> dict:
        """The gantries' queues at the end and how often a realized flow missed its command."""
        missed = sum(int(np.sum(np.abs(record["achieved"][a] - record["commands"][a]) > 1e-9))
                     for a in self.actuators)
        return {"gantry_queues_veh": self.queues(), "missed_commands": missed}
