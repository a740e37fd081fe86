"""The SUMO plant's configuration: ``SumoPlantConfig`` (network, demand, meter, sensing, SUMO options)
and ``SensingParams`` and ``DriverDraw``, their checks, and their dict form (``to_dict`` / ``from_dict``, the scenario
files' JSON), with the option sets and sensing constants the plant shares, and the plausibility
warnings of a configuration (``ramp_warnings``)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

from calibration.cf_noise import HeadwayNoise
from sumo_net.demand import DemandParams, DemandProfile
from sumo_net.network import NetworkParams
from sumo_net.vtypes import CarVariant, VehicleMix, VehicleType

from .metering import MeterParams
from .vsl import VSLParams

BACKENDS = ("libsumo", "traci")

# Which vehicles the plant reads every SUMO step. "sensed" (default, fast): only those near the
# controlled segment, through one context subscription of the edge ``seg`` (SUMO collects them inside
# its step); "all" (exact per-vehicle mode): every vehicle in the network is subscribed (network-wide
# braking events; trajectories anywhere on the mainline).
VEHICLE_MODES = ("sensed", "all")
# Samples are kept for mainline x in [-SENSE_MARGIN, L + SENSE_MARGIN] (m): the segments of Edie's
# trajectories that cross x = 0 or x = L need the sample just outside (at most one step of travel,
# 14 m at the speed limit). The context subscription's range (m, geometric distance from the edge
# ``seg``) covers that margin with room to spare.
SENSE_MARGIN = 50.0
CONTEXT_RANGE = 60.0


# Where the cells' Edie totals come from: "trajectories" (default): the plant reads the vehicles near the
# segment every SUMO step and computes Edie's totals (calibration.edie); "detectors": SUMO's lane-area
# detectors aggregate them inside SUMO (cosim.sumo.detector_sensing; no vehicle is read per step);
# "both": the trajectories feed the controller and the detectors run beside them (to compare the two
# on the same run; ``SumoPlant.detector_measurements``).
SENSING_SOURCES = ("trajectories", "detectors", "both")
FINE_DT = 10.0  # s: the runner's fine space-time cells (run_sumo's dt_fine default), a multiple of the detector interval


@dataclass(frozen=True)
class SensingParams:
    """Edie sensing. dx: cell length (m, must divide L); window: time window (s) ending at the
    measurement time (None: the last control period); source: one of ``SENSING_SOURCES``."""

    dx: float = 25.0
    window: float | None = None
    source: str = "trajectories"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dx) and self.dx > 0):
            raise ValueError(f"sensing dx must be positive (m), got {self.dx!r}")
        if self.window is not None and not (math.isfinite(self.window) and self.window > 0):
            raise ValueError(f"sensing window must be positive (s) or None, got {self.window!r}")
        if self.source not in SENSING_SOURCES:
            raise ValueError(f"sensing source must be one of {', '.join(SENSING_SOURCES)}, got {self.source!r}")


DRIVER_MODELS = ("idm", "w99")
DRAW_SEED_OFFSET = 1000  # the run with seed s draws its drivers with draw seed DRAW_SEED_OFFSET + s
POPULATION_KEYS = ("parameters", "log_mean", "log_cov", "log_shift", "bounds")


@dataclass(frozen=True)
class DriverDraw:
    """Car drivers drawn afresh for every run: the run with seed s draws ``types`` drivers (equal shares)
    from ``population``, the log-normal population of a car-following calibration (``cosim sumo-drivers``:
    its parameters, log-mean, log-covariance, log-shift, bounds and fixed values), with draw seed
    ``seed_offset + s`` (``cosim.sumo.drivers.run_mix``). Every run then meets other drivers of the same
    population, and a median over seeds is one over draws of the drivers, not over one draw. model:
    "idm" or "w99"; action_step_s: SUMO's actionStepLength of the drivers (None: every step)."""

    model: str
    population: dict = field(hash=False)
    types: int = 100
    action_step_s: float | None = None
    seed_offset: int = DRAW_SEED_OFFSET

    def __post_init__(self) -> None:
        if self.model not in DRIVER_MODELS:
            raise ValueError(f"driver_draw model {self.model!r}: must be one of {', '.join(DRIVER_MODELS)}")
        if isinstance(self.types, bool) or not isinstance(self.types, int) or not 2 <= self.types <= 1000:
            raise ValueError(f"driver_draw types {self.types!r}: must be an integer in [2, 1000]")
        if isinstance(self.seed_offset, bool) or not isinstance(self.seed_offset, int) or self.seed_offset < 0:
            raise ValueError(f"driver_draw seed_offset {self.seed_offset!r}: must be a non-negative integer")
        a = self.action_step_s
        if a is not None and (isinstance(a, bool) or not isinstance(a, (int, float)) or not 0 < a <= 10):
            raise ValueError(f"driver_draw action_step_s {a!r}: must be in (0, 10] s or null")
        pop = self.population if isinstance(self.population, dict) else {}
        missing = [k for k in POPULATION_KEYS if k not in pop]
        if missing:
            raise ValueError(f"driver_draw population: missing {', '.join(missing)} (a population of cosim "
                             "sumo-drivers' report)")
        kind = pop.get("kind", "lognormal")
        if kind not in ("lognormal", "empirical"):
            raise ValueError(f"driver_draw population kind {kind!r}: must be lognormal or empirical")
        if kind == "empirical":
            rows = pop.get("values")
            if (not isinstance(rows, list) or not rows
                    or any(not isinstance(r, list) or len(r) != len(pop["parameters"]) for r in rows)):
                raise ValueError("driver_draw population values: an empirical population needs one row of "
                                 f"{len(pop['parameters'])} values ({', '.join(pop['parameters'])}) per fitted driver")

    def draw_seed(self, seed: int) -> int:
        """The draw seed of the run with seed ``seed``."""
        return self.seed_offset + int(seed)

    def to_dict(self) -> dict:
        return {"model": self.model, "population": self.population, "types": self.types,
                "action_step_s": self.action_step_s, "seed_offset": self.seed_offset}


@dataclass(frozen=True)
class SumoPlantConfig:
    """Everything that defines a SUMO plant run except the controller.

    step_length: SUMO step (s). warmup: simulated time (s) before control starts, run at the fixed
    command warmup_q_out (veh/s; None: C - (r_min + r_max)/2). trajectory_range: mainline x range
    (m) of the logged trajectory samples (None: the controlled segment [0, L]). time_to_teleport:
    SUMO's jam teleport (s); -1 (default) disables it, so that ramp vehicles held by a long red are
    never teleported past the meter (teleports and collisions are counted in ``totals``).
    fcd: also write SUMO's FCD output (large).
    sample_warmup: sample the vehicles during the whole warm-up (default: only its last sensing window
    plus two steps, which is all the first measurement needs; the results are the same, tested).
    loops: induction loops (SUMO e1 detectors) on every lane at x = 0 and x = L, SUMO's own counts
    (``SumoPlant.loop_data`` after close; ``run_sumo`` reports them per control period).
    loop_period: their aggregation interval (s); None: 60 s for a plant used directly; ``run_sumo``
    sets the largest interval dividing both the warm-up and the control period.
    sumo_args: extra SUMO command-line options (e.g. ("--threads", "1")).
    vsl: the speed-limit gantry of the network's VSL zone (``cosim.sumo.vsl.VSLParams``; used only when
    ``network.vsl_length > 0`` and a controller commands the inlet).
    driver_draw: the car drivers drawn afresh for every run from a fitted population (``DriverDraw``); the
    demand's mix then holds one draw of them (what reads the plant without running it, such as the jam
    density of the design calibration) and every run replaces its cars by its own draw; None: the mix's cars.
    driver_noise: the IDM car drivers' drifting headway (``calibration.cf_noise.HeadwayNoise``; the plant
    sets every such car's tau through SUMO every ``period_s``, seeded by the run's seed); None: fixed.
    backend: "libsumo" (SUMO in this process; one simulation per process) or "traci" (SUMO in a
    child process, over a socket; slower). gui: run sumo-gui in the loop (needs backend "traci" and a
    display; the simulation starts at once and the window closes at the end).
    netconvert: path of the netconvert binary (None: ``sumo_net.network.find_binary``).
    vehicles: "sensed" (default) reads every step only the vehicles within ``CONTEXT_RANGE`` of the
    segment (one context subscription: the same sensing samples, fields, counts at x = 0 and x = L and
    segment totals as "all", tested; the bottleneck discharge then comes from SUMO's loops at the count
    point, emergency braking from SUMO's own count, hard braking and the ramp share of emergency
    braking are not available: NaN); "all" subscribes every vehicle (the exact per-vehicle mode:
    braking events of every vehicle, trajectories anywhere). sensing.source = "detectors" needs
    "sensed" and no trajectory_range (it records no trajectories); its detector interval divides the
    warm-up, the window, the loop period and 10 s, and every control period must be a multiple of it.
    demand.horizon is extended to cover warmup + the run by the runner. The default mainline demand
    steps down at 600 s, the default warm-up: change the two together.
    """

    network: NetworkParams = field(default_factory=NetworkParams)
    demand: DemandParams = field(default_factory=DemandParams)
    meter: MeterParams = field(default_factory=MeterParams)
    sensing: SensingParams = field(default_factory=SensingParams)
    step_length: float = 0.5
    warmup: float = 600.0
    warmup_q_out: float | None = 0.75
    trajectory_range: tuple[float, float] | None = None
    time_to_teleport: float = -1.0
    fcd: bool = False
    sample_warmup: bool = False
    loops: bool = True
    loop_period: float | None = None
    sumo_args: tuple[str, ...] = ()
    netconvert: str | None = None
    backend: str = "libsumo"
    gui: bool = False
    vehicles: str = "sensed"
    vsl: VSLParams = field(default_factory=VSLParams)
    driver_noise: HeadwayNoise | None = None
    driver_draw: DriverDraw | None = None

    def __post_init__(self) -> None:
        L = self.network.segment_length
        n = L / self.sensing.dx
        if abs(n - round(n)) > 1e-9:
            raise ValueError(f"sensing dx = {self.sensing.dx} m does not divide the segment length {L} m")
        if not (0 < self.step_length <= 1.0):
            raise ValueError(f"step_length must be in (0, 1] s, got {self.step_length!r}")
        if not (math.isfinite(self.warmup) and self.warmup >= 0):
            raise ValueError(f"warmup must be >= 0 (s), got {self.warmup!r}")
        if self.loop_period is not None and not (math.isfinite(self.loop_period) and self.loop_period > 0):
            raise ValueError(f"loop_period must be positive (s) or None, got {self.loop_period!r}")
        if isinstance(self.sumo_args, str) or not all(isinstance(a, str) for a in self.sumo_args):
            raise ValueError(f"sumo_args must be a tuple of strings, got {self.sumo_args!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}")
        if self.meter.heads != self.network.ramp_lanes:
            raise ValueError(f"meter heads = {self.meter.heads} must equal network ramp_lanes = "
                             f"{self.network.ramp_lanes} (one signal head per ramp lane)")
        if self.gui and self.backend != "traci":
            raise ValueError("gui=True needs backend='traci' (libsumo has no GUI)")
        if self.vehicles not in VEHICLE_MODES:
            raise ValueError(f"vehicles must be one of {', '.join(VEHICLE_MODES)}, got {self.vehicles!r}")
        if self.sensing.source != "trajectories" and self.network.has_gantries:
            raise ValueError(f"sensing source {self.sensing.source!r} places its cell detectors on the one edge seg; a "
                             "network with gantries (segment in several edges) senses by the trajectories")
        if self.sensing.source == "detectors":
            if self.vehicles != "sensed":
                raise ValueError("sensing source 'detectors' reads no vehicle per step: it needs vehicles='sensed'")
            if self.trajectory_range is not None:
                raise ValueError("sensing source 'detectors' records no trajectories: trajectory_range must be None")
            if self.sample_warmup:
                raise ValueError("sensing source 'detectors' samples no vehicles: sample_warmup must be False")
        if self.driver_noise is not None:
            k = self.driver_noise.period_s / self.step_length
            if abs(k - round(k)) > 1e-6:
                raise ValueError(f"driver_noise period_s {self.driver_noise.period_s:g} s must be a multiple of the "
                                 f"step {self.step_length:g} s")
        act = None if self.driver_draw is None else self.driver_draw.action_step_s
        if act is not None and (abs(act / self.step_length - round(act / self.step_length)) > 1e-6
                                or round(act / self.step_length) < 1):
            raise ValueError(f"driver_draw action_step_s {act:g} s must be a multiple of the step {self.step_length:g} s")
        if self.vehicles == "sensed" and self.trajectory_range is not None:
            lo, hi = self.trajectory_range
            if lo < -SENSE_MARGIN or hi > L + SENSE_MARGIN:
                raise ValueError(f"trajectory_range {self.trajectory_range} m reaches beyond the sensed region "
                                 f"[{-SENSE_MARGIN:g}, {L + SENSE_MARGIN:g}] m: use vehicles='all'")

    @property
    def q_warmup(self) -> float:
        m = self.meter
        return m.capacity - 0.5 * (m.r_min + m.r_max) if self.warmup_q_out is None else self.warmup_q_out

    def to_dict(self) -> dict:
        return {
            "network": self.network.to_dict(),
            "demand": self.demand.to_dict(),
            "meter": self.meter.to_dict(),
            # the source only where it is not the default: digests of configurations from before the option stay
            "sensing": {k: v for k, v in asdict(self.sensing).items()
                        if k != "source" or v != "trajectories"},
            "step_length": self.step_length,
            "warmup": self.warmup,
            "warmup_q_out": self.q_warmup,
            "trajectory_range": list(self.trajectory_range) if self.trajectory_range else None,
            "time_to_teleport": self.time_to_teleport,
            "fcd": self.fcd,
            "sample_warmup": self.sample_warmup,
            "loops": self.loops,
            "loop_period": self.loop_period,
            "sumo_args": list(self.sumo_args),
            "netconvert": self.netconvert,
            "backend": self.backend,
            "gui": self.gui,
            "vehicles": self.vehicles,
            # the gantry only where it can act (or was changed): the digest of a plant without a zone
            # is the one from before the VSL option
            **({"vsl": self.vsl.to_dict()} if self.network.has_vsl or self.vsl != VSLParams() else {}),
            # only where drivers drift: the digests of plants without it stay
            **({"driver_noise": self.driver_noise.to_dict()} if self.driver_noise is not None else {}),
            # only where every run draws its drivers: the digests of plants with fixed types stay
            **({"driver_draw": self.driver_draw.to_dict()} if self.driver_draw is not None else {}),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "SumoPlantConfig":
        """The inverse of ``to_dict`` (also of its JSON form: lists for tuples); keys missing from d
        take the defaults, unknown keys are refused (ValueError naming them)."""
        return _config_from_dict(d)


def _known(cls, d: dict, what: str) -> dict:
    names = {f.name for f in fields(cls)}
    bad = sorted(set(d) - names)
    if bad:
        raise ValueError(f"unknown {what} key(s) {', '.join(bad)}; allowed: {', '.join(sorted(names))}")
    for f in fields(cls):  # a number field given a string, list, object or boolean: name the key
        v = d.get(f.name)
        if (isinstance(f.default, (int, float)) and not isinstance(f.default, bool)
                and isinstance(v, (str, list, dict, bool))):
            raise ValueError(f"{what} key {f.name} = {v!r} must be a number")
    return dict(d)


def _profile(d: dict) -> DemandProfile:
    d = _known(DemandProfile, d, "demand profile")
    if d.get("t_end", 0.0) is None:
        d["t_end"] = math.inf
    return DemandProfile(**d)


def _vtype(d: dict) -> VehicleType:
    d = _known(VehicleType, d, "vehicle type")
    if "cf_params" in d:
        pairs = d["cf_params"]
        ok = isinstance(pairs, (list, tuple)) and all(
            isinstance(p, (list, tuple)) and len(p) == 2 and isinstance(p[0], str) and isinstance(p[1], (int, float))
            and not isinstance(p[1], bool) and math.isfinite(p[1]) for p in pairs)
        if not ok:
            raise ValueError(f"vehicle type key cf_params = {pairs!r} must be a list of [name, number] pairs, "
                             'e.g. [["cc2", 8.0]]')
        d["cf_params"] = tuple((k, float(v)) for k, v in pairs)
    return VehicleType(**d)


def _variant(v) -> CarVariant:
    if not isinstance(v, dict) or set(v) != {"vtype", "share"}:
        raise ValueError(f"car variant must be an object with keys share, vtype; got {v!r}")
    return CarVariant(vtype=_vtype(v["vtype"]), share=v["share"])


def _config_from_dict(d: dict) -> SumoPlantConfig:
    d = _known(SumoPlantConfig, d, "SUMO plant config")
    if "network" in d:
        d["network"] = NetworkParams(**_known(NetworkParams, d["network"], "network"))
    if "demand" in d:
        dd = _known(DemandParams, d["demand"], "demand")
        for k in ("mainline", "ramp"):
            if k in dd:
                dd[k] = _profile(dd[k])
        if "mix" in dd:
            mix = _known(VehicleMix, dd["mix"], "vehicle mix")
            for k in ("car", "truck"):
                if k in mix:
                    mix[k] = _vtype(mix[k])
            if "variants" in mix:
                mix["variants"] = tuple(_variant(v) for v in mix["variants"])
            dd["mix"] = VehicleMix(**mix)
        d["demand"] = DemandParams(**dd)
    if "meter" in d:
        d["meter"] = MeterParams(**_known(MeterParams, d["meter"], "meter"))
    if "sensing" in d:
        d["sensing"] = SensingParams(**_known(SensingParams, d["sensing"], "sensing"))
    if "vsl" in d:
        d["vsl"] = VSLParams(**_known(VSLParams, d["vsl"], "vsl"))
    if d.get("driver_noise") is not None:
        if not isinstance(d["driver_noise"], dict):
            raise ValueError(f"driver_noise = {d['driver_noise']!r} must be an object with sigma, correlation_s, period_s")
        d["driver_noise"] = HeadwayNoise.from_dict(d["driver_noise"])
    if d.get("driver_draw") is not None:
        if not isinstance(d["driver_draw"], dict):
            raise ValueError(f"driver_draw = {d['driver_draw']!r} must be an object with model, population, types, "
                             "action_step_s, seed_offset")
        d["driver_draw"] = DriverDraw(**_known(DriverDraw, d["driver_draw"], "driver_draw"))
    if d.get("trajectory_range") is not None:
        d["trajectory_range"] = tuple(float(v) for v in d["trajectory_range"])
    if "sumo_args" in d:
        d["sumo_args"] = tuple(d["sumo_args"])
    return SumoPlantConfig(**d)


CAR_SPACE_M = 7.5  # m of ramp per queued car (length 5 m + minGap 2.5 m)


def ramp_warnings(config: SumoPlantConfig, summary: dict | None = None) -> list[str]:
    """Plausibility warnings of a SUMO plant (the run goes on): a ramp demand above what the meter can pass
    (r_max), and after a run a ramp queue longer than the ramp holds (its queue stood on the mainline
    or waited for insertion)."""
    out = []
    r_max, ramp = config.meter.r_max, config.demand.ramp
    peak = max(ramp.base, ramp.high if ramp.kind != "constant" else ramp.base)
    if peak > r_max * 1.0001:
        out.append(f"warning: the ramp demand {peak * 3600:.0f} veh/h is {peak / r_max:.1f} times the meter's highest rate "
                   f"r_max {r_max * 3600:.0f} veh/h: the ramp queue grows without bound (the run goes on)")
    storage = config.network.ramp_length * config.network.ramp_lanes / CAR_SPACE_M
    q = (summary or {}).get("ramp_queue_max")
    if q is not None and math.isfinite(q) and q > 1.2 * storage:
        out.append(f"warning: the ramp queue reached {q:.0f} vehicles; the ramp ({config.network.ramp_length:g} m, "
                   f"{config.network.ramp_lanes} lane(s)) holds about {storage:.0f}: the rest waited to enter the network")
    return out
