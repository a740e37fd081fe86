"""Ramp-meter actuation: commanded mainline outflow -> metering rate -> the signal (1-2 cars per green, 1-2 heads).

The merge downstream of the controlled segment is capacity-limited (lane drop), so in congestion

    mainline outflow at x = L  =  C - ramp flow,

with C the bottleneck discharge capacity (veh/s). A commanded outflow q_out is therefore realized by
the metering rate

    r(t) = clip(C - q_out(t), r_min, r_max)          (veh/s)

(``MeterParams.rate``). C is a parameter: the default is the discharge measured with
``cosim.sumo.plant.measure_capacity`` on the default network and vehicle types (docs/sumo.md gives
the run and the number); re-measure it when the network or the vehicle types change.

The rate is realized by the meter's signal (``RampMeter``), ``cars_per_green`` cars per green (1, or 2:
bulk metering) on ``heads`` signal heads (1, or 2: two-lane metering, one head per ramp lane): a credit
grows at r veh/s (at most ``credit_cap`` cars are banked: 2 x cars_per_green); when a head is red, at
least ``min_red`` has passed since its red began and cars_per_green cars of credit are there, it turns
green; it turns red (after ``amber`` s of amber when amber > 0) as soon as cars_per_green vehicles have
crossed its stop line, and every crossing uses up one car of credit. Two heads alternate: the head
whose turn it is turns green only while the other one is not green (amber may overlap), because both
lanes feed the one lane behind the meter; so one head's red overlaps the other's green and the
releases come about one crossing time apart. With a queue on the ramp the mean release rate is
then r, so the ramp flow equals r. Without a queue the light rests green, and the next arriving car
passes at once: the ramp flow is then min(r, ramp demand) (after an empty spell at most credit_cap
cars pass in quick succession). r_max is bounded by the shortest cycle of a head, min_red + amber plus
the time cars_per_green cars need to cross from standstill (about 2 s for the first, 1.5-2 s for the
next): ``MeterParams`` refuses r_max > heads x cars_per_green / (min_red + amber).

Spill-back limit (queue override, ``MeterParams.queue_max``): when the ramp queue (vehicles on the
ramp edge plus ramp vehicles due but not yet inserted, i.e. queued back beyond the ramp entrance)
reaches queue_max vehicles, the meter runs at r_max whatever the command, until the queue has fallen
to queue_max - queue_release (default min(5, queue_max)). Off by default (queue_max = None): the controllers' commands are then
realized as computed, and the ramp queue is reported.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sumo_net.network import METER_TLS
from cosim.metrics import tracking_error  # noqa: F401  (the measure lives with the others)


@dataclass(frozen=True)
class MeterParams:
    """Meter settings. capacity C, r_min, r_max in veh/s; times in s."""

    capacity: float = 0.95  # 3420 veh/h, measured with measure_capacity (docs/sumo.md)
    r_min: float = 0.05  # 180 veh/h
    r_max: float = 0.25  # 900 veh/h
    min_red: float = 2.0
    queue_max: int | None = None  # vehicles; None: no spill-back limit
    queue_release: int | None = None  # vehicles below queue_max at which it ends; None: min(5, queue_max)
    cars_per_green: int = 1  # 1: one car per green; 2: bulk metering (green until two cars crossed)
    heads: int = 1  # signal heads, one per ramp lane at the meter (must equal NetworkParams.ramp_lanes)
    amber: float = 0.0  # s of amber after each green (0: straight to red)

    def __post_init__(self) -> None:
        for name in ("capacity", "r_max", "min_red"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"meter {name} must be positive and finite, got {v!r}")
        if not 0.0 <= self.r_min <= self.r_max:
            raise ValueError(f"need 0 <= r_min <= r_max (veh/s), got r_min={self.r_min}, r_max={self.r_max}")
        if self.capacity > 3.0:
            raise ValueError(f"capacity {self.capacity} veh/s is implausible: pass veh/s, not veh/h")
        if self.queue_max is not None and not (isinstance(self.queue_max, int) and self.queue_max >= 1):
            raise ValueError(f"meter queue_max must be a positive whole number of vehicles or None, got {self.queue_max!r}")
        if self.queue_release is not None and not (
                isinstance(self.queue_release, int) and self.queue_release >= 1
                and (self.queue_max is None or self.queue_release <= self.queue_max)):
            raise ValueError(f"meter queue_release must be a whole number in [1, queue_max], got {self.queue_release!r}")
        if not (isinstance(self.cars_per_green, int) and self.cars_per_green in (1, 2)):
            raise ValueError(f"meter cars_per_green must be 1 or 2, got {self.cars_per_green!r}")
        if not (isinstance(self.heads, int) and self.heads in (1, 2)):
            raise ValueError(f"meter heads must be 1 or 2 (ramp lanes at the meter), got {self.heads!r}")
        if not (isinstance(self.amber, (int, float)) and math.isfinite(self.amber) and 0.0 <= self.amber <= 10.0):
            raise ValueError(f"meter amber must be in [0, 10] s, got {self.amber!r}")
        if self.r_max > self.heads * self.cars_per_green / (self.min_red + self.amber) + 1e-12:
            raise ValueError(
                f"r_max = {self.r_max} veh/s needs cycles shorter than min_red + amber = "
                f"{self.min_red + self.amber} s for {self.cars_per_green} car(s) per green on {self.heads} head(s)")

    def rate(self, q_out: float) -> float:
        """Metering rate r = clip(C - q_out, r_min, r_max) (veh/s) for a commanded outflow q_out (veh/s)."""
        if not math.isfinite(q_out):
            raise ValueError(f"commanded outflow must be finite, got {q_out!r}")
        return float(np.clip(self.capacity - q_out, self.r_min, self.r_max))

    @property
    def release(self) -> int:
        """Vehicles below queue_max at which the spill-back override ends."""
        if self.queue_release is not None:
            return self.queue_release
        return min(5, self.queue_max) if self.queue_max is not None else 5

    def outflow_range(self) -> tuple[float, float]:
        """The commanded outflows (veh/s) the meter can realize without saturating: [C - r_max, C - r_min]."""
        return self.capacity - self.r_max, self.capacity - self.r_min

    @property
    def credit_cap(self) -> float:
        """Cars of credit banked at most (bounds the burst after an empty ramp): 2 x cars_per_green."""
        return 2.0 * self.cars_per_green

    def to_dict(self) -> dict:
        return asdict(self)


CREDIT_CAP = 2.0  # cars of credit banked at most with one car per green (MeterParams.credit_cap)


class RampMeter:
    """Signal logic of the meter's heads, advanced once per SUMO step. No SUMO calls here.

    ``advance(dt, rate, crossed, queue)``: dt is the step (s), rate the metering rate (veh/s) for this
    step, crossed the vehicles that crossed the stop line during the step just simulated (an int, or
    one count per head), queue the ramp queue after the step (vehicles, for the spill-back limit).
    Returns the signal state for the next step, one character per head: "G" green, "y" amber, "r" red.
    A whole-number ``crossed`` is credited to the green head (else the head in amber).
    """

    def __init__(self, params: MeterParams):
        self.params = params
        self.reset()

    def reset(self) -> None:
        n = self.params.heads
        self.phase = ["r"] * n
        self.time_in_state = [math.inf] * n
        self.served = [0] * n  # cars crossed during the current green (and its amber)
        self.turn = 0  # the head that turns green next
        self.credit = 1.0  # cars
        self.released = 0
        self.override = False

    @property
    def green(self) -> bool:
        return "G" in self.phase

    def _per_head(self, crossed) -> list[int]:
        n = self.params.heads
        if isinstance(crossed, (int, np.integer)):
            per = [0] * n
            if crossed:
                k = next((i for i in range(n) if self.phase[i] == "G"), None)
                if k is None:
                    k = next((i for i in range(n) if self.phase[i] == "y"), 0)
                per[k] = int(crossed)
            return per
        per = [int(c) for c in crossed]
        if len(per) != n:
            raise ValueError(f"crossed has {len(per)} counts for {n} head(s)")
        return per

    def advance(self, dt: float, rate: float, crossed=0, queue: int = 0) -> str:
        p = self.params
        per = self._per_head(crossed)
        total = sum(per)
        self.released += total
        if p.queue_max is not None:
            if queue >= p.queue_max:
                self.override = True
            elif queue <= p.queue_max - p.release:
                self.override = False
            if self.override:
                rate = p.r_max
        # the credit keeps growing during a green (a car needs a moment to cross from standstill;
        # capping it there would lengthen every cycle by that moment); at most credit_cap cars are banked
        self.credit = min(p.credit_cap, self.credit + rate * dt) - total
        for i in range(p.heads):
            self.time_in_state[i] += dt
            self.served[i] += per[i]
            if self.phase[i] == "G":
                if self.served[i] >= p.cars_per_green:
                    self.phase[i] = "y" if p.amber > 0 else "r"
                    self.time_in_state[i] = 0.0
            elif self.phase[i] == "y" and self.time_in_state[i] >= p.amber - 1e-9:
                self.phase[i], self.time_in_state[i] = "r", 0.0
        k = self.turn
        if (self.phase[k] == "r" and "G" not in self.phase and self.time_in_state[k] >= p.min_red
                and self.credit >= p.cars_per_green - 1e-9):
            self.phase[k], self.time_in_state[k], self.served[k] = "G", 0.0, 0
            self.turn = (k + 1) % p.heads
        return "".join(self.phase)


def write_signal_replay(path, times, states, end: float, tls_id: str | None = None) -> "Path":
    """An additional file with a fixed-time program for the meter's traffic light that replays a
    recorded signal: phase k shows states[k] from times[k] (SUMO time, s; times[0] = 0) to
    times[k + 1], the last one until ``end``. Loaded into SUMO it runs the same signal without a
    client (``cosim.bench.bench_sumo`` times SUMO alone on the closed loop's own signal)."""
    t = np.asarray(times, dtype=float)
    if t.size == 0 or abs(t[0]) > 1e-9 or np.any(np.diff(t) <= 0) or end <= t[-1]:
        raise ValueError("signal replay needs change times from 0, increasing, before the end")
    dur = np.diff(np.append(t, end))
    phases = "".join(f'        <phase duration="{d:g}" state="{st}"/>\n' for d, st in zip(dur, states))
    path = Path(path)
    path.write_text('<additional>\n'
                    f'    <tlLogic id="{tls_id or METER_TLS}" type="static" programID="replay" offset="0">\n'
                    f'{phases}    </tlLogic>\n</additional>\n')
    return path
