"""SPECIALIST: dynamic speed limits against moving jams by shock-wave theory (a practitioners' baseline).

After Hegyi, Hoogendoorn, Schreuder, Stoelhorst, Viti, "SPECIALIST: a dynamic speed limit control
algorithm based on shock wave theory", IEEE ITSC 2008 (field test on the Dutch A12: Hegyi and
Hoogendoorn, ITSC 2010), implemented from its published logic on the project's measurement (Edie cells)
and gantry layout. States (density rho, flow q, pooled over the lanes):

    1  inflow: the cells upstream of the jam tail;      2  jam: the jam's cells;
    3  outflow: the cells downstream of the jam head;   4  speed-limited: the area upstream of the tail
       under the limit v4: rho4 = min(rho1, rho_e(v4)), q4 = rho4 min(v4, V(rho4)) on the design FD
       (the vehicles in the area when the signs switch on slow to v4; rho_e(v4) is the densest state that
       still moves at v4);
    1' the traffic that reaches the area after activation, compressed to the limit: rho1' = min(q1/v4,
       rho_e(v4)), q1' = rho1' v4.

Shock speeds w_ab = (q_b - q_a) / (rho_b - rho_a): the jam head moves at w23, its tail, once state 4
feeds it, at w42; the area's tail (the 1'-4 boundary, v4 where both lie on q = rho v4) starts at the
upstream end x_up of the limited area. Resolvable (the published condition): q4 < q3 (the jam then
shrinks: w42 > w23), and it dissolves, after t_d = length / (w42 - w23), before the area's tail reaches
its tail (t_c = (x_tail - x_up) / (w_a - w42)): the area must reach D = t_d (w_a - w42) upstream of the
tail. Activation: a resolvable jam whose head moves upstream (w23 < 0): every zone (the inlet's before
x = 0 and each gantry's, the vsl_length m upstream of it) that overlaps [x_tail - D, x_tail] shows v4;
no zone layout reaches that far: no activation. Termination: a zone's limit is lifted once the area's
tail has passed its gantry, all of them once the jam has dissolved (t_d passed and no jam measured) or
after ``max_duration``; limits stay at least ``min_duration``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .cascade import equilibrium_density
from .fd import DesignModel
from .measurement import Measurement

KMH = 1.0 / 3.6


@dataclass(frozen=True)
class SpecialistParams:
    """The tuning (speeds m/s, lengths m, times s).

    v_limit: the limit shown in the limited area (60 km/h, as on the A12). v_jam: a cell is in a jam below
    this speed (35 km/h) ... rho_jam: ... and above this density (veh/m; None: the design FD's critical
    density). min_jam: shortest jam (50 m). state_length: cells used for the inflow and outflow states
    next to the jam (150 m each side). margin: the resolvability condition asks q4 <= (1 - margin) q3 (0.05).
    v_off: the limit shown when none is active (100 km/h, the road's). min_duration, max_duration: a plan
    holds its limits at least 60 s and at most 900 s."""

    v_limit: float = 60.0 * KMH
    v_jam: float = 35.0 * KMH
    rho_jam: float | None = None
    min_jam: float = 50.0
    state_length: float = 150.0
    margin: float = 0.05
    v_off: float = 100.0 * KMH
    min_duration: float = 60.0
    max_duration: float = 900.0

    def __post_init__(self) -> None:
        for name in ("v_limit", "v_jam", "min_jam", "state_length", "v_off", "max_duration"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"SPECIALIST {name} must be positive, got {v!r}")
        if not self.v_jam < self.v_limit < self.v_off:
            raise ValueError("SPECIALIST needs v_jam < v_limit < v_off")
        if not (0.0 <= self.margin < 1.0 and 0.0 <= self.min_duration <= self.max_duration):
            raise ValueError("SPECIALIST needs margin in [0, 1) and 0 <= min_duration <= max_duration")
        if self.rho_jam is not None and not (math.isfinite(self.rho_jam) and self.rho_jam > 0):
            raise ValueError(f"SPECIALIST rho_jam must be positive (veh/m) or None, got {self.rho_jam!r}")

    @classmethod
    def for_model(cls, model: DesignModel) -> "SpecialistParams":
        """The published tuning (jam below 35 km/h, limit 60 km/h) brought to the design model's road: a jam
        is slower than min(35 km/h, 0.7 v*), and the limit is the largest speed up to 60 km/h whose
        equilibrium flow on the design FD's congested branch is at most (1 - margin) q*: the limited area
        must pass less than a jam's outflow (about q* on a road congested at equilibrium) for the jam to
        dissolve, SPECIALIST's resolvability condition."""
        base = cls()
        v_star, q_star, fd = model.eq.v_star, model.eq.q_star, model.eq.fd
        v_jam = min(base.v_jam, 0.7 * v_star)
        target = (1.0 - base.margin) * q_star

        def flow(v: float) -> float:
            return equilibrium_density(fd, v) * v

        hi = min(base.v_limit, float(fd.V(critical_density(fd))))  # the congested branch: flow rises with v
        if flow(hi) <= target:
            return cls(v_limit=hi, v_jam=v_jam)
        lo = v_jam
        if flow(lo) >= target:
            raise ValueError(f"SPECIALIST: no limit above the jam speed {v_jam / KMH:.1f} km/h passes less than "
                             f"(1 - margin) q* = {target * 3600:.0f} veh/h on this design model")
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if flow(mid) < target else (lo, mid)
        return cls(v_limit=lo, v_jam=v_jam)


@dataclass(frozen=True)
class Jam:
    """A jam on the measured cells: tail and head positions (m; cell edges), cells [i0, i1), and the
    states (rho, q) in it (2), upstream of it (1) and downstream of it (3)."""

    x_tail: float
    x_head: float
    i0: int
    i1: int
    s1: tuple[float, float]
    s2: tuple[float, float]
    s3: tuple[float, float]


@dataclass(frozen=True)
class Plan:
    """A resolvable jam's shock-wave plan: the states, speeds (m/s), t_d (s to dissolve), the extent D (m)
    the limited area needs upstream of the tail, the zones that show the limit and its upstream end."""

    jam: Jam
    s4: tuple[float, float]
    w23: float
    w42: float
    w_area: float
    t_dissolve: float
    extent: float
    zones: tuple[str, ...]
    x_up: float


def critical_density(fd, n: int = 2000) -> float:
    """The density of the design FD's largest flow rho V(rho) (veh/m)."""
    r = np.linspace(fd.rho_m / n, fd.rho_m, n)
    q = r * np.array([float(fd.V(x)) for x in r])
    return float(r[int(np.argmax(q))])


def shock(a: tuple[float, float], b: tuple[float, float], same: float) -> float:
    """Speed (m/s) of the boundary between states a and b (rho, q); ``same`` where their densities agree."""
    d = b[0] - a[0]
    return same if abs(d) < 1e-9 else (b[1] - a[1]) / d


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[i0, i1) of every run of True cells."""
    m = np.r_[False, mask, False].astype(int)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def _state(m: Measurement, sl: np.ndarray) -> tuple[float, float]:
    return float(np.mean(m.rho[sl])), float(np.mean(m.q[sl]))


def detect_jam(m: Measurement, p: SpecialistParams, rho_jam: float) -> Jam | None:
    """The most downstream jam (speed below v_jam, density above rho_jam, at least min_jam long) with free
    cells on both sides (its inflow and outflow states measured); None if there is none."""
    dx = float(m.x[1] - m.x[0])
    jam = (m.v < p.v_jam) & (m.rho > rho_jam)
    k = max(1, int(round(p.state_length / dx)))
    for i0, i1 in reversed(_runs(jam)):
        if (i1 - i0) * dx < p.min_jam - 1e-9 or i0 == 0 or i1 == m.x.size:
            continue
        up = np.arange(max(0, i0 - k), i0)
        up = up[~jam[up]]
        down = np.arange(i1, min(m.x.size, i1 + k))
        down = down[~jam[down]]
        if up.size and down.size:
            return Jam(float(m.x[i0] - dx / 2), float(m.x[i1 - 1] + dx / 2), i0, i1, _state(m, up),
                       _state(m, np.arange(i0, i1)), _state(m, down))
    return None


def plan_for(jam: Jam, model: DesignModel, p: SpecialistParams, zones: dict[str, tuple[float, float]]) -> Plan | None:
    """The shock-wave plan of a jam, or None when it is not resolvable with these zones (name -> (start,
    end) in m): q4 not below (1 - margin) q3, the head not moving upstream, or no zone reaching the
    extent D upstream of the tail."""
    fd, v4 = model.eq.fd, p.v_limit
    rho_c4 = equilibrium_density(fd, v4)
    rho4 = min(jam.s1[0], rho_c4)
    s4 = (rho4, rho4 * min(v4, float(fd.V(max(rho4, 1e-12)))))
    s1b = (min(jam.s1[1] / v4, rho_c4), min(jam.s1[1] / v4, rho_c4) * v4)
    w23 = shock(jam.s2, jam.s3, 0.0)
    w42 = shock(s4, jam.s2, 0.0)
    w_area = shock(s4, s1b, v4)
    if not (s4[1] <= (1.0 - p.margin) * jam.s3[1] and w23 < 0.0 and w42 > w23):
        return None
    t_d = (jam.x_head - jam.x_tail) / (w42 - w23)
    extent = t_d * max(w_area - w42, 0.0)
    need = jam.x_tail - extent
    chosen = {n: z for n, z in zones.items() if z[0] < jam.x_tail and z[1] > need}
    if not chosen or min(z[0] for z in chosen.values()) > need + 1e-9:
        return None
    x_up = min(z[0] for z in chosen.values())
    return Plan(jam, s4, w23, w42, w_area, t_d, extent, tuple(sorted(chosen, key=lambda n: zones[n][0])), x_up)


class Specialist:
    """SPECIALIST on a road with speed-limit zones: commands {"outlet": q* (the meter at its fixed rate),
    "<zone>_limit": v (m/s)} for the inlet zone and every gantry (v_off where no limit is active).

    model: the design model (its FD gives the limited state and the jam threshold); gantries: positions
    (m) of the gantries inside the segment; zone_length: the zone upstream of each (and of x = 0: the inlet
    zone), m; params: the tuning (``SpecialistParams``). ``plan`` holds the active plan (None: no limit),
    ``t_on`` its activation time; ``activations`` counts the plans."""

    name = "specialist"

    def __init__(self, model: DesignModel, gantries: tuple[float, ...] = (), zone_length: float = 250.0,
                 params: SpecialistParams | None = None):
        if not (math.isfinite(zone_length) and zone_length > 0):
            raise ValueError(f"SPECIALIST needs a zone length > 0 (m), got {zone_length!r}")
        self.model, self.params = model, params or SpecialistParams()
        self.zones = {"inlet": (-zone_length, 0.0),
                      **{f"gantry{k + 1}": (x - zone_length, x) for k, x in enumerate(gantries)}}
        self.actuators = ("outlet", *(f"{z}_limit" for z in self.zones))
        rho = self.params.rho_jam
        self.rho_jam = critical_density(model.eq.fd) if rho is None else rho
        self.reset()

    def reset(self) -> None:
        self.plan: Plan | None = None
        self.t_on = -math.inf
        self.lifted: set[str] = set()
        self.activations = 0

    def _update(self, t: float, m: Measurement) -> None:
        p = self.params
        jam = detect_jam(m, p, self.rho_jam)
        if self.plan is not None:
            age = t - self.t_on
            gone = age >= self.plan.t_dissolve and jam is None
            if age >= p.min_duration and (gone or age >= p.max_duration):
                self.plan = None
            else:  # lift the zones whose gantry the area's tail has passed
                tail = self.plan.x_up + self.plan.w_area * age
                self.lifted |= {n for n in self.plan.zones if self.zones[n][1] <= tail and age >= p.min_duration}
                if set(self.plan.zones) <= self.lifted:
                    self.plan = None
            if self.plan is not None:
                return
        self.lifted = set()
        if jam is not None:
            plan = plan_for(jam, self.model, p, self.zones)
            if plan is not None:
                self.plan, self.t_on = plan, t
                self.activations += 1

    def command(self, t: float, m: Measurement) -> dict:
        self._update(t, m)
        p = self.params
        on = set(self.plan.zones) - self.lifted if self.plan is not None else set()
        return {"outlet": self.model.eq.q_star,
                **{f"{z}_limit": p.v_limit if z in on else p.v_off for z in self.zones}}
