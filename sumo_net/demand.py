"""Seeded demand for the on-ramp network: explicit vehicle departures in a SUMO route file.

A demand profile is a rate q(t) in veh/s (constant, peak or step). Departures are drawn as a
non-homogeneous Poisson process by thinning with an explicit ``numpy.random.Generator`` seeded from
``DemandParams.seed``, separately for the mainline and the ramp, so the same seed writes the same
file byte for byte. Vehicle types (and the truck draw) come from ``sumo_net.vtypes``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .network import MAINLINE_ROUTE, RAMP_ROUTE
from .vtypes import VehicleMix

PROFILE_KINDS = ("constant", "peak", "step")


MAX_RATE = 3.0  # veh/s (10,800 veh/h, six lanes' worth): a rate above it was most likely given in veh/h


@dataclass(frozen=True)
class DemandProfile:
    """Arrival rate q(t) (veh/s) over time t (s).

    kind "constant": q(t) = base.
    kind "step": q(t) = base for t < t_start, = high after.
    kind "peak": trapezoid: base until t_start, linear ramp up to ``high`` over ``ramp_time``,
        ``high`` until t_end, linear ramp down to ``base`` over ``ramp_time``.
    """

    kind: str = "constant"
    base: float = 1.0
    high: float = 1.0
    t_start: float = 0.0
    t_end: float = math.inf
    ramp_time: float = 300.0

    def __post_init__(self) -> None:
        if self.kind not in PROFILE_KINDS:
            raise ValueError(f"demand profile kind must be one of {PROFILE_KINDS}, got {self.kind!r}")
        for name in ("base", "high"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"demand rate {name} must be finite and >= 0 (veh/s), got {v!r}")
        if self.base > MAX_RATE or self.high > MAX_RATE:
            raise ValueError(
                f"demand rates are in veh/s; {max(self.base, self.high)} veh/s = "
                f"{3600 * max(self.base, self.high):.0f} veh/h is implausible (did you pass veh/h?)"
            )
        if self.ramp_time <= 0 or self.t_end < self.t_start:
            raise ValueError("need ramp_time > 0 and t_end >= t_start")

    @classmethod
    def constant(cls, rate: float) -> "DemandProfile":
        return cls("constant", base=rate, high=rate)

    @classmethod
    def step(cls, before: float, after: float, t_step: float) -> "DemandProfile":
        return cls("step", base=before, high=after, t_start=t_step)

    @classmethod
    def peak(cls, base: float, high: float, t_start: float, t_end: float, ramp_time: float = 300.0) -> "DemandProfile":
        return cls("peak", base=base, high=high, t_start=t_start, t_end=t_end, ramp_time=ramp_time)

    def rate(self, t: np.ndarray | float) -> np.ndarray:
        """q(t) in veh/s."""
        t = np.asarray(t, dtype=float)
        if self.kind == "constant":
            return np.full_like(t, self.base)
        if self.kind == "step":
            return np.where(t < self.t_start, self.base, self.high)
        up = np.clip((t - self.t_start) / self.ramp_time, 0.0, 1.0)
        down = np.clip((t - self.t_end) / self.ramp_time, 0.0, 1.0)
        return self.base + (self.high - self.base) * (up - down)

    def max_rate(self) -> float:
        return max(self.base, self.high)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["t_end"] = None if math.isinf(self.t_end) else self.t_end
        return d


@dataclass(frozen=True)
class DemandParams:
    """Mainline and ramp demand over [0, horizon] s, seeded.

    Defaults: mainline 1.2 veh/s (4320 veh/h) for the first 600 s (fills the segment with the queue
    during the plant's 600 s warm-up), then 0.75 veh/s (2700 veh/h, the open-loop outflow command of
    docs/sumo.md, so the queue neither grows nor shrinks on average); ramp 0.22 veh/s (792 veh/h, above
    the open-loop metering rate: a ramp queue stands, so the meter sets the ramp flow).
    depart_speed: SUMO departSpeed ("desired": insert only where the vehicle can drive at its desired
    speed; "max" inserts slow vehicles behind slow leaders and throttles the buffer edge).
    mainline_depart_lane: SUMO departLane on the buffer edge ("free": least occupied lane).
    """

    mainline: DemandProfile = field(default_factory=lambda: DemandProfile.step(1.2, 0.75, 600.0))
    ramp: DemandProfile = field(default_factory=lambda: DemandProfile.constant(0.22))
    horizon: float = 3600.0
    seed: int = 0
    mix: VehicleMix = field(default_factory=VehicleMix)
    depart_speed: str = "desired"
    mainline_depart_lane: str = "free"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"horizon must be positive (s), got {self.horizon!r}")
        if not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")

    def to_dict(self) -> dict:
        return {
            "mainline": self.mainline.to_dict(),
            "ramp": self.ramp.to_dict(),
            "horizon": self.horizon,
            "seed": int(self.seed),
            "mix": self.mix.to_dict(),
            "depart_speed": self.depart_speed,
            "mainline_depart_lane": self.mainline_depart_lane,
        }


def poisson_departures(profile: DemandProfile, horizon: float, rng: np.random.Generator) -> np.ndarray:
    """Departure times (s) in [0, horizon) of a Poisson process with rate profile.rate(t), by thinning."""
    lam = profile.max_rate()
    if lam <= 0:
        return np.zeros(0)
    n = rng.poisson(lam * horizon)
    t = np.sort(rng.uniform(0.0, horizon, size=n))
    keep = rng.uniform(0.0, lam, size=n) < profile.rate(t)
    return t[keep]


def generate_departures(params: DemandParams) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{"main": (times, is_truck), "ramp": (times, is_truck)}, from independent child seeds."""
    return {name: (t, types == params.mix.truck.id) for name, (t, types) in generate_typed_departures(params).items()}


def generate_typed_departures(params: DemandParams) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{"main": (times, type ids), "ramp": (times, type ids)}, from independent child seeds: per stream
    the Poisson times, then the truck draw, then (only with car variants) the car type draw, then (only
    with HOVs) the HOV draw."""
    ss = np.random.SeedSequence(int(params.seed))
    mix = params.mix
    out = {}
    for (name, profile), child in zip((("main", params.mainline), ("ramp", params.ramp)), ss.spawn(2)):
        rng = np.random.default_rng(child)
        t = poisson_departures(profile, params.horizon, rng)
        truck = rng.uniform(size=t.size) < mix.truck_share
        types = np.full(t.size, mix.car.id, dtype=object)
        if mix.variants:
            types[:] = mix.draw_car_types(rng.uniform(size=t.size))
        types[truck] = mix.truck.id
        if mix.hov_share > 0:  # after every other draw: a mix without HOVs keeps its stream
            types = mix.draw_hov(types, rng.uniform(size=t.size))
        out[name] = (t, types)
    return out


def write_routes(params: DemandParams, path: Path | str, mainline_route: tuple[str, ...] = MAINLINE_ROUTE) -> Path:
    """Write vTypes, the two routes and all vehicles (sorted by departure) to ``path``.
    mainline_route: the mainline's edges (``NetworkParams.mainline_route()``: with the VSL zone when
    the network has one)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    deps = generate_typed_departures(params)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
    lines += ["    " + vt.to_xml() for vt in params.mix.types()]
    lines.append(f'    <route id="main" edges={quoteattr(" ".join(mainline_route))}/>')
    lines.append(f'    <route id="ramp" edges={quoteattr(" ".join(RAMP_ROUTE))}/>')
    rows = []
    for name, (times, types) in deps.items():
        lane = params.mainline_depart_lane if name == "main" else "best"
        for k, (t, vt) in enumerate(zip(times, types)):
            rows.append((round(float(t), 2), name, k, str(vt), lane))
    rows.sort(key=lambda r: (r[0], r[1], r[2]))
    for t, name, k, vt, lane in rows:
        lines.append(
            f'    <vehicle id="{name}.{k}" type="{vt}" route="{name}" depart="{t:.2f}" '
            f'departLane="{lane}" departSpeed="{params.depart_speed}"/>'
        )
    lines.append("</routes>")
    path.write_text("\n".join(lines) + "\n")
    return path
