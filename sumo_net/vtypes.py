"""Vehicle types for the on-ramp scenario (SUMO ``<vType>`` elements).

Why these values produce stop-and-go waves in the open loop (measured in docs/sumo.md):

- Car following is SUMO's W99 model (Wiedemann 1999, psycho-physical): drivers do not hold an
  equilibrium gap but oscillate between a minimum and a maximum following distance. ``cc2`` is the
  extra following distance drivers let open before closing in again ("following variation", m) and
  ``cc7`` the acceleration of this oscillation (m/s^2). With ``cc2`` = 8 m (SUMO's default is 4 m)
  the oscillations of one driver are passed on and amplified upstream, and the dense queue upstream
  of the lane drop breaks into stop-and-go waves (speeds from 0 to 30-50 km/h, about one wave
  every 1.5-2 min at a fixed point, travelling upstream at about 15 km/h). ``tau`` (W99's ``cc1``,
  headway time) = 1.0 s.
  Krauss (sigma 0.5-0.9, step 0.5-1 s, with or without reaction delay) and IDM (a = 0.5-1.5 m/s^2,
  T = 0.8-1.2 s, with or without a 1-1.5 s action step) gave homogeneous slow queues (temporal
  speed standard deviation 2-5 km/h in the queue) on this network, so they are not the default.
- ``accel`` = 2.6 m/s^2 and ``decel`` = 4.5 m/s^2 bound W99's accelerations (SUMO's defaults).
- Speed factor ``normc(1, 0.1, 0.8, 1.2)``: desired speeds vary +-10 %, drawn by SUMO from
  ``--seed``.
- Lane changing (LC2013): ``lcCooperative`` = 1 (drivers open gaps for merging ramp vehicles, so the
  acceleration lane does not deadlock), ``lcSpeedGain`` = 1 (SUMO's default), ``lcKeepRight`` = 0.5,
  ``lcAssertive`` = 1.5 (ramp vehicles accept shorter gaps at the end of the acceleration lane),
  ``lcImpatience`` = 0.5 (waiting vehicles grow more assertive).
- ``sigma`` = 0: W99 has its own variability; no Krauss-type dawdling.

A truck share (``VehicleMix.truck_share``, default 0) adds a second type; it is off by default so
that the open-loop numbers in docs/sumo.md are for passenger cars only.

A heterogeneous car population (``VehicleMix.variants``, default none): further car types, each with
its share of the cars (the rest drive ``car``), e.g. timid and aggressive W99 drivers whose ``cc1`` and
standstill gap differ. The demand generator draws each non-truck vehicle's type from the seeded demand
stream (after the truck draw, so a mix without variants writes the same route file as one without the variants field).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, replace
from xml.sax.saxutils import quoteattr

import numpy as np

CAR_TYPE = "car"
TRUCK_TYPE = "truck"


# SUMO's model-specific car-following attributes, by carFollowModel (SUMO 1.28, data/xsd/types/route.xsd),
# accepted in ``VehicleType.cf_params``; the model names are SUMO's. cc0 (W99's standstill distance) is
# read by this project (cosim.sumo.calibrate_segment); SUMO itself takes it from minGap.
_ACC = ("speedControlGain", "speedControlMinGap", "gapClosingControlGainSpeed", "gapClosingControlGainSpace",
        "gapControlGainSpeed", "gapControlGainSpace", "collisionAvoidanceGainSpeed", "collisionAvoidanceGainSpace",
        "collisionAvoidanceOverride", "applyDriverState")
_CC = ("c1", "ccDecel", "constSpacing", "kp", "lambda", "omegaN", "tauEngine", "xi", "lanesCount", "ccAccel",
       "ploegKp", "ploegKd", "ploegH", "flatbedKa", "flatbedKv", "flatbedKp", "flatbedD", "flatbedH")
CF_MODEL_PARAMS: dict[str, tuple[str, ...]] = {
    "Krauss": (), "KraussOrig1": (), "KraussPS": (), "KraussX": (), "SKOrig": (),
    "IDM": ("delta", "stepping"),
    "IDMM": ("adaptTime", "adaptFactor", "stepping"),
    "EIDM": ("delta", "stepping", "tPersDrive", "tpreview", "treaction", "tPersEstimate", "ccoolness", "sigmaleader",
             "sigmagap", "sigmaerror", "jerkmax", "epsilonacc", "taccmax", "Mflatness", "Mbegin", "vehdynamics",
             "maxvehpreview"),
    "W99": ("cc0", "cc1", "cc2", "cc3", "cc4", "cc5", "cc6", "cc7", "cc8", "cc9"),
    "Wiedemann": ("security", "estimation"),
    "ACC": _ACC,
    "CACC": _ACC + ("speedControlGainCACC", "gapClosingControlGainGap", "gapClosingControlGainGapDot",
                    "gapControlGainGap", "gapControlGainGapDot", "collisionAvoidanceGainGap",
                    "collisionAvoidanceGainGapDot", "tauCACCToACC"),
    "Daniel1": ("tmp1", "tmp2", "tmp3", "tmp4", "tmp5"), "SmartSK": ("tmp1", "tmp2", "tmp3", "tmp4", "tmp5"),
    "PWagner2009": ("tauLast", "apProb"), "BKerner": ("k", "phi"), "Rail": (), "CC": _CC,
}
# attributes of every model that may also go in cf_params (the rest of the vType's are its own fields)
CF_COMMON_PARAMS = ("apparentDecel", "sigmaStep", "collisionMinGapFactor", "speedDev", "desiredMaxSpeed",
                    "maxSpeedLat", "minGapLat", "impatience", "jmCrossingGap", "jmDriveAfterYellowTime",
                    "jmDriveAfterRedTime", "jmDriveRedSpeed", "jmIgnoreKeepClearTime", "jmIgnoreFoeSpeed",
                    "jmIgnoreFoeProb", "jmIgnoreJunctionFoeProb", "jmSigmaMinor", "jmStoplineGap",
                    "jmTimegapMinor", "lcStrategic", "lcOvertakeRight", "lcSigma", "lcPushy", "lcPushyGap",
                    "lcLookaheadLeft", "lcSpeedGainRight", "lcAccelLat", "lcTimeToImpatience")
LANE_CHANGE_MODELS = ("LC2013", "SL2015", "DK2008", "LC2013_CC", "default")
# (lo, hi] accepted per vType number (SI); beyond them a value is a unit mistake (km/h for m/s) or absurd
VTYPE_RANGES = {"length": (0.0, 50.0), "minGap": (0.0, 20.0), "maxSpeed": (0.0, 70.0), "accel": (0.0, 10.0),
                "decel": (0.0, 15.0), "emergencyDecel": (0.0, 20.0), "tau": (0.0, 10.0)}
_DISTRIBUTION = re.compile(r"(norm|normc|uniform|lognormal|gamma)\((-?[0-9.eE+]+)(,-?[0-9.eE+]+){0,3}\)|[0-9.eE+]+")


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
        for name, (lo, hi) in VTYPE_RANGES.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"vType {self.id}: {name} = {v!r} must be a number")
            if not (math.isfinite(v) and lo < v <= hi):
                raise ValueError(f"vType {self.id}: {name} = {v!r} is outside ({lo:g}, {hi:g}] (SI units: m, m/s, "
                                 "m/s^2, s)")
        self._check_models()
        if not 0.0 <= self.sigma <= 1.0:
            raise ValueError(f"vType {self.id}: sigma must be in [0, 1], got {self.sigma!r}")
        if self.emergencyDecel < self.decel:
            raise ValueError(f"vType {self.id}: emergencyDecel must be >= decel")

    def _check_models(self) -> None:
        """carFollowModel, laneChangeModel, speedFactor and cf_params against what SUMO knows."""
        if self.carFollowModel not in CF_MODEL_PARAMS:
            raise ValueError(f"vType {self.id}: unknown carFollowModel {self.carFollowModel!r}; allowed: "
                             f"{', '.join(CF_MODEL_PARAMS)}")
        if self.laneChangeModel not in LANE_CHANGE_MODELS:
            raise ValueError(f"vType {self.id}: unknown laneChangeModel {self.laneChangeModel!r}; allowed: "
                             f"{', '.join(LANE_CHANGE_MODELS)}")
        if not isinstance(self.speedFactor, str) or not _DISTRIBUTION.fullmatch(self.speedFactor.replace(" ", "")):
            raise ValueError(f"vType {self.id}: speedFactor {self.speedFactor!r} is not a number or a distribution "
                             "such as normc(1,0.1,0.8,1.2), norm(1,0.1) or uniform(0.9,1.1)")
        own = CF_MODEL_PARAMS[self.carFollowModel]
        for k, _ in self.cf_params:
            if k not in own and k not in CF_COMMON_PARAMS:
                fields = " (a vType key of its own: set it there)" if k in VehicleType.__dataclass_fields__ else ""
                raise ValueError(f"vType {self.id}: cf_params {k!r} is not a parameter of carFollowModel "
                                 f"{self.carFollowModel}{fields}; its parameters: {', '.join(own) or 'none'} "
                                 "(and SUMO's common ones, sumo_net.vtypes.CF_COMMON_PARAMS)")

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
class CarVariant:
    """A further car type and its share (0..1] of the non-truck vehicles."""

    vtype: VehicleType
    share: float

    def __post_init__(self) -> None:
        if not isinstance(self.vtype, VehicleType):
            raise ValueError(f"car variant: vtype must be a VehicleType, got {type(self.vtype).__name__}")
        ok = isinstance(self.share, (int, float)) and not isinstance(self.share, bool)
        if not (ok and math.isfinite(self.share) and 0.0 < self.share <= 1.0):
            raise ValueError(f"car variant {self.vtype.id}: share must be in (0, 1], got {self.share!r}")


@dataclass(frozen=True)
class VehicleMix:
    """The vehicle types and the share of trucks (0..1) drawn per vehicle by the demand generator.

    variants: further car types with their shares of the non-truck vehicles (sum <= 1); the rest of
    the cars drive ``car``. Type ids must be distinct.
    hov_share: the share of the cars that are high-occupancy vehicles, allowed on the network's HOV lanes
    (``NetworkParams.hov_lanes``): each car type has an HOV twin (``hov_twin``: the same driver, SUMO vClass
    ``hov``), drawn for a car with this probability after its type. 0 (the default): no twin, the route
    files of a mix without it.
    """

    car: VehicleType = DEFAULT_CAR
    truck: VehicleType = DEFAULT_TRUCK
    truck_share: float = 0.0
    variants: tuple[CarVariant, ...] = ()
    hov_share: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.truck_share <= 1.0:
            raise ValueError(f"truck_share must be in [0, 1], got {self.truck_share!r}")
        if (isinstance(self.hov_share, bool) or not isinstance(self.hov_share, (int, float))
                or not 0.0 <= self.hov_share <= 1.0):
            raise ValueError(f"hov_share must be in [0, 1] (the share of the cars that are HOV), got {self.hov_share!r}")
        object.__setattr__(self, "variants", tuple(self.variants))
        for v in self.variants:
            if not isinstance(v, CarVariant):
                raise ValueError(f"variants must be CarVariant entries, got {type(v).__name__}")
        cars = [self.car.id] + [v.vtype.id for v in self.variants]
        ids = [self.car.id, self.truck.id] + cars[1:]
        if self.hov_share > 0:  # the twins' ids too: a car named "<type>-hov" would be a twin
            ids += [hov_id(i) for i in cars]
        if len(set(ids)) != len(ids):
            raise ValueError(f"vehicle type ids must be distinct, got {ids}")
        total = sum(v.share for v in self.variants)
        if total > 1.0 + 1e-9:
            raise ValueError(f"the car variants' shares must sum to at most 1, got {total:g}")

    def car_shares(self) -> list[tuple[VehicleType, float]]:
        """The car types with their shares of the non-truck vehicles (``car`` first, with the rest)."""
        rest = 1.0 - sum(v.share for v in self.variants)
        return [(self.car, max(rest, 0.0))] + [(v.vtype, v.share) for v in self.variants]

    def types(self) -> list[VehicleType]:
        """Every type a vehicle may drive: the cars (with their HOV twins when ``hov_share`` > 0), the truck
        when there are trucks."""
        cars = [vt for vt, share in self.car_shares() if share > 0 or vt is self.car]
        if self.hov_share > 0:
            cars += [hov_twin(vt) for vt in cars]
        return cars + [self.truck] if self.truck_share > 0 else cars

    def draw_hov(self, types: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The type ids with the cars whose uniform u is below ``hov_share`` turned into their HOV twins
        (``types``: an object array of type ids; the truck stays)."""
        out = np.array(types, dtype=object)
        hov = (np.asarray(u) < self.hov_share) & (out != self.truck.id)
        out[hov] = [hov_id(t) for t in out[hov]]
        return out

    def draw_car_types(self, u: np.ndarray) -> list[str]:
        """Car type ids for uniforms u in [0, 1): the type whose cumulative share interval holds u."""
        shares = self.car_shares()
        edges = np.cumsum([s for _, s in shares])
        idx = np.minimum(np.searchsorted(edges, np.asarray(u), side="right"), len(shares) - 1)
        return [shares[i][0].id for i in idx]

    def to_dict(self) -> dict:
        d = {"car": asdict(self.car), "truck": asdict(self.truck), "truck_share": self.truck_share}
        if self.variants:  # only when used, so the existing presets keep their files
            d["variants"] = [{"vtype": asdict(v.vtype), "share": v.share} for v in self.variants]
        if self.hov_share:
            d["hov_share"] = self.hov_share
        return d


HOV_SUFFIX = "-hov"


def hov_id(type_id: str) -> str:
    """The id of a car type's HOV twin."""
    return f"{type_id}{HOV_SUFFIX}"


def hov_twin(vt: VehicleType) -> VehicleType:
    """The HOV twin of a car type: the same vehicle and driver, SUMO vClass ``hov`` (id ``hov_id``)."""
    return replace(vt, id=hov_id(vt.id), vClass="hov")
