"""Vehicle types for the on-ramp scenario (SUMO ``<vType>`` elements).

Why these values produce stop-and-go waves in the open loop:

- Car following is SUMO's Krauss model with a large driver imperfection ``sigma`` (0.7; SUMO's
  default is 0.5). Krauss drivers randomly decelerate by up to ``sigma * accel`` per second; in
  dense queued traffic these random decelerations are amplified upstream (the same mechanism as the
  Nagel-Schreckenberg cellular automaton), so the queue behind the bottleneck breaks into
  stop-and-go waves that travel upstream at about 15-20 km/h instead of a homogeneous slow queue.
- ``tau`` = 1.2 s (desired time headway) and ``minGap`` = 2.5 m give a saturation flow of roughly
  1800-2000 veh/h per lane, so a 3 -> 2 lane drop caps the merge at about 3600-4000 veh/h.
- A low acceleration (``accel`` = 1.5 m/s^2) slows the discharge from a stop, which lengthens the
  stopped phases of the waves; ``decel`` = 4.5 m/s^2 is SUMO's default comfortable braking.
- Speed factor ``normc(1, 0.1, 0.8, 1.2)``: desired speeds vary +-10 %, sampled by SUMO from
  ``--seed``.
- Lane changing (LC2013): ``lcCooperative`` = 1 (drivers open gaps for merging ramp vehicles, so the
  acceleration lane does not deadlock), ``lcSpeedGain`` = 1.5 (frequent speed-gain lane changes
  perturb the queue: cut-ins trigger braking waves), ``lcKeepRight`` = 0.5, ``lcAssertive`` = 1.5
  (ramp vehicles accept shorter gaps at the end of the acceleration lane), ``lcImpatience`` = 0.5
  (waiting vehicles grow more assertive).

A truck share (``truck_share``, default 0) adds a second type; it is off by default so that the
open-loop numbers in docs/sumo.md are for passenger cars only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from xml.sax.saxutils import quoteattr

CAR_TYPE = "car"
TRUCK_TYPE = "truck"


@dataclass(frozen=True)
class VehicleType:
    """One SUMO vType (SI units: m, s, m/s, m/s^2; sigma and lc* dimensionless)."""

    id: str = CAR_TYPE
    vClass: str = "passenger"
    length: float = 5.0
    minGap: float = 2.5
    maxSpeed: float = 40.0
    accel: float = 2.6
    decel: float = 4.5
    emergencyDecel: float = 9.0
    sigma: float = 0.0
    tau: float = 1.0
    speedFactor: str = "normc(1,0.1,0.8,1.2)"
    carFollowModel: str = "W99"
    actionStepLength: float | None = None  # reaction/decision interval (s); None: every SUMO step
    startupDelay: float | None = None  # extra delay (s) before accelerating from standstill
    laneChangeModel: str = "LC2013"
    lcCooperative: float = 1.0
    lcSpeedGain: float = 1.0
    lcKeepRight: float = 0.5
    lcAssertive: float = 1.5
    lcImpatience: float = 0.5
    emissionClass: str | None = "HBEFA4/PC_petrol_Euro-4"  # None: SUMO's default for the vClass
    # model-specific car-following attributes written as they are, e.g. W99's cc2 and cc7
    cf_params: tuple[tuple[str, float], ...] = (("cc2", 8.0), ("cc7", 0.25))

    def __post_init__(self) -> None:
        for name in ("length", "minGap", "maxSpeed", "accel", "decel", "emergencyDecel", "tau"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"vType {self.id}: {name} must be positive, got {v!r}")
        if not 0.0 <= self.sigma <= 1.0:
            raise ValueError(f"vType {self.id}: sigma must be in [0, 1], got {self.sigma!r}")
        if self.emergencyDecel < self.decel:
            raise ValueError(f"vType {self.id}: emergencyDecel must be >= decel")

    def to_xml(self) -> str:
        d = asdict(self)
        extra = d.pop("cf_params")
        items = [(k, v) for k, v in d.items() if v is not None] + [(k, v) for k, v in extra]
        attrs = " ".join(f"{k}={quoteattr(str(v))}" for k, v in items)
        return f"<vType {attrs}/>"


DEFAULT_CAR = VehicleType()
DEFAULT_TRUCK = VehicleType(
    id=TRUCK_TYPE,
    vClass="truck",
    length=12.0,
    minGap=3.0,
    maxSpeed=25.0,
    accel=0.8,
    decel=4.0,
    emergencyDecel=7.0,
    tau=1.5,
    speedFactor="normc(1,0.05,0.9,1.1)",
    lcSpeedGain=0.5,
    emissionClass=None,
)


@dataclass(frozen=True)
class VehicleMix:
    """The vehicle types and the share of trucks (0..1) drawn per vehicle by the demand generator."""

    car: VehicleType = DEFAULT_CAR
    truck: VehicleType = DEFAULT_TRUCK
    truck_share: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.truck_share <= 1.0:
            raise ValueError(f"truck_share must be in [0, 1], got {self.truck_share!r}")

    def types(self) -> list[VehicleType]:
        return [self.car, self.truck] if self.truck_share > 0 else [self.car]

    def to_dict(self) -> dict:
        return {"car": asdict(self.car), "truck": asdict(self.truck), "truck_share": self.truck_share}
