"""The SUMO plant: a microscopic on-ramp freeway segment in place of the PDE plant.

``SumoPlant`` holds the run (``reset``, ``_step_period(q_out, dt)``, ``measure() -> Measurement``,
``close``); the closed loop drives it through ``cosim.sumo.runner.SumoLoopPlant``, whose
``step(commands, dt)`` is the loop's plant step:

- ``reset(seed)`` builds the network (netconvert), writes the seeded demand and the SUMO
  configuration into the plant's work folder, starts SUMO in-process through libsumo (one simulation
  per process: libsumo's limitation) and runs the warm-up (``warmup`` s at the fixed outflow command
  ``warmup_q_out``) so that the segment is congested when control starts. Plant time t = SUMO time -
  warmup.
- ``_step_period(q_out, dt)`` turns the commanded mainline outflow into the metering rate
  r = clip(C - q_out, r_min, r_max) (``metering.MeterParams.rate``) and advances SUMO by dt seconds
  (a whole number of SUMO steps), driving the ramp-meter signal with the one-car-per-green logic
  (``metering.RampMeter``) every step. ``_step_period(q_out, dt, q_in=...)`` also commands the inflow at x = 0
  through the variable speed limit of the network's zone before the segment (``cosim.sumo.vsl``; only
  when ``NetworkParams.vsl_length > 0``); ``gantries={"gantry1": q, ...}`` commands the flow across the
  gantries inside the segment (``NetworkParams.gantries``) by the same rule, and ``limits={"inlet": v,
  "gantry1": v, ...}`` sets the limits of the zones directly (m/s, clipped and quantised as a sign shows).
- ``measure()`` computes Edie's fields on the cells of the controlled segment from every vehicle's
  position and speed sampled at every SUMO step during the last sensing window (a sliding window
  when it is longer than the control period: sums of cached blocks, ``_sliding_edie``;
  ``calibration.edie``: density = time spent / (dx dt), flow = distance travelled / (dx dt), speed = flow / density, all
  lanes pooled). Cells without vehicles in the window have no Edie speed (NaN); they are filled by
  linear interpolation between the nearest non-empty cells (constant extrapolation at the ends), or
  with the mainline speed limit if the whole segment was empty (free road).

Logged per control period (``log``): commanded outflow and metering rate, achieved mainline outflow
(vehicles crossing x = L, the segment end), bottleneck discharge (all vehicles crossing a point
100 m into the lane-drop edge), ramp flow (vehicles crossing the meter's stop line),
ramp queue (vehicles on the ramp edge plus ramp vehicles waiting for insertion), mainline vehicles
waiting for insertion. SUMO's own fuel and CO2 emissions (HBEFA4 model) come from its emission edge
data (``sumo_net.detectors.write_emissions``), summed over the segment and the network after ``close``.
Trajectory samples (vehicle id, t, x along the mainline with x = 0 at the segment start, speed, lane)
are kept for x in ``trajectory_range`` for an NGSIM-style export.

Per SUMO step the plant reads three subscribed variables per vehicle (lane id, lane position, speed)
into arrays, of the vehicles near the segment (``SumoPlantConfig.vehicles = "sensed"``, one context
subscription, the default) or of every vehicle (``"all"``, the exact per-vehicle mode); everything
else (crossing counts, meter passages, braking, sensing and trajectory samples) is array arithmetic
on vehicle indices assigned at departure.

With ``SensingParams.source = "detectors"`` no vehicle is read per step for sensing: SUMO's lane-area
detectors per vType, lane and cell aggregate the cells' Edie totals and e1 loops one vehicle length
before x = 0 and x = L count the front crossings (``cosim.sumo.detector_sensing``); the plant reads
their output at each control period. "both" runs them beside the default sampling (for comparisons).

libsumo is imported only when a plant starts (``cosim.sumo.backend``), so importing this module needs no
SUMO installation. The configuration lives in ``cosim.sumo.config`` (re-exported here), the sensing pieces
in ``cosim.sumo.sensing``, the speed-limit zones and the inflow pulse in ``cosim.sumo.actuators``, the
totals in ``cosim.sumo.stats``.
"""


from __future__ import annotations

import bisect
import collections
import functools
import math
import operator
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.edie import EdieFields, edie_fields
from models.measurement import Measurement
from sumo_net import network as netmod
from sumo_net.config import SumoConfig, write_sumocfg
from sumo_net.demand import DemandParams, generate_departures, write_routes
from sumo_net.detectors import (EmissionData, LoopData, SummaryData, bottleneck_position, cell_detector_id,
                                length_groups, read_emissions, read_loops, read_summary, write_cells,
                                write_emissions, write_loops)
from sumo_net.network import build_network, find_binary

from .actuators import GantryZone, check_gantry_names, pulse_departures, set_zone_limit, sign_limit
from .backend import SumoStartError, capture_stderr, import_backend
from .config import (BACKENDS, CONTEXT_RANGE, FINE_DT, SENSE_MARGIN, SENSING_SOURCES, VEHICLE_MODES, SensingParams,
                     SumoPlantConfig)
from .detector_sensing import CellOutput, interval
from .driver_noise import HeadwayDrift
from .metering import RampMeter
from .sensing import LaneTable, TrajectoryLog, fill_speed, fine_time_edges, merged_contexts, no_fields, sliding_totals
from .stats import add_braking_events, clear_totals, new_totals, output_totals
from .vsl import shown_limit, speed_limit

# the names this module has always offered (configuration, sensing helpers, the start error)
__all__ = ["BACKENDS", "CONTEXT_RANGE", "FINE_DT", "SENSE_MARGIN", "SENSING_SOURCES", "VEHICLE_MODES", "SensingParams",
           "SumoPlant", "SumoPlantConfig", "SumoStartError", "fill_speed", "fine_time_edges", "no_fields"]

# Per-vehicle state, indexed by the vehicle's departure number: (attribute, initial value, dtype, extra
# shape). x and speed in the previous sampled step (NaN: not seen), passed the meter, a mainline vehicle,
# hard / emergency braking in the previous step, the vType's decel and emergencyDecel (m/s^2).
_PER_VEHICLE = (("_prev_x", np.nan, float, ()), ("_prev_v", np.nan, float, ()), ("_past_meter", False, bool, ()),
                ("_is_main", False, bool, ()), ("_braking", False, bool, (2,)), ("_decel", np.inf, float, ()),
                ("_edecel", np.inf, float, ()))
_PAIR = np.dtype((float, 2))  # (lane position, speed) of one vehicle, read in one pass


class SumoPlant:
    """SUMO on-ramp plant driven through libsumo (see the module docstring).

    work_dir: folder for the generated network, demand, configuration and SUMO's outputs
    (default: a temporary folder, removed by ``close``).
    """

    def __init__(self, config: SumoPlantConfig, work_dir: str | Path | None = None):
        self.config = config
        self._own_dir = work_dir is None
        self._tmp: tempfile.TemporaryDirectory | None = None
        self.work_dir = Path(work_dir) if work_dir is not None else None
        self.L = config.network.segment_length
        self.x_edges = np.linspace(0.0, self.L, int(round(self.L / config.sensing.dx)) + 1)
        self.x = 0.5 * (self.x_edges[1:] + self.x_edges[:-1])
        self._offsets = config.network.edge_offsets()
        # internal junction lanes on the mainline are placed at the start of the next edge
        self._internal = {
            ":n_seg": 0.0,
            ":n_merge": self.L,
            ":n_accend": self._offsets[netmod.EDGE_PRE],
            ":n_drop": self._offsets[netmod.EDGE_DOWN],
        }
        if config.network.has_vsl:
            self._internal[":n_vsl"] = self._offsets[netmod.EDGE_VSL]
        self._pieces = tuple(e for e, _, _ in config.network.segment_pieces())  # the segment's edges
        for e in self._pieces[1:]:  # the junctions between them (gantries)
            self._internal[f":n_{e}"] = self._offsets[e]
        self._running = False
        self._started = False  # a run's state laid out (reset got past SUMO's start); stays after close
        self._t0 = 0.0
        self.sumo_time = 0.0
        self._loop_file = self._cells = self._emission_file = None
        self._det_only = False
        self.pulse_vehicles = 0  # vehicles the inflow pulse added in the current run
        self._ls = None
        self.loop_data: LoopData | None = None
        self.emission_data: EmissionData | None = None
        self.summary_data: SummaryData | None = None
        self.timings: dict[str, float] = {}

    # ----------------------------------------------------------------------------------- set-up
    def reset(self, seed: int = 0) -> None:
        """(Re)start SUMO with this seed (demand draw and SUMO's --seed) and run the warm-up.

        Errors: SumoStartError (libsumo missing, SUMO refusing the configuration or options, with
        SUMO's messages), FileNotFoundError (a SUMO binary missing), RuntimeError (netconvert
        failing); the plant is closed (and a temporary work folder removed) before they propagate.
        """
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        seed = int(seed)
        libsumo = import_backend(self.config.backend)

        self.close()
        self.loop_data = None
        try:
            self._reset(libsumo, seed)
        except BaseException:
            self.close()
            raise

    def _start_sumo(self, cmd: list[str]) -> None:
        ls = self._ls
        err = None
        with capture_stderr() as cap:
            try:
                ls.start(cmd)
            except Exception as e:  # libsumo.TraCIException / FatalTraCIError
                err = e
        if err is not None:
            lines = [ln for ln in cap[0].splitlines() if ln.strip()]
            detail = "\n".join(lines[-20:]) or "(SUMO printed no message)"
            raise SumoStartError(f"SUMO failed to start: {err}\ncommand: {' '.join(cmd)}\nSUMO said:\n{detail}") from err
        self._running = True

    def _reset(self, libsumo, seed: int) -> None:
        """Lay out a run: its files written, SUMO started on them, the run's state, the warm-up, then
        the totals cleared at control start."""
        t_start = time.perf_counter()
        self._ls = libsumo
        self._started = False
        self._t0 = 0.0
        cmd, demand = self._write_run_files(seed)
        self._start_sumo(cmd)
        self.seed = seed
        self.meter = RampMeter(self.config.meter)
        self._init_vehicle_state(libsumo.constants, demand)
        noise = self.config.driver_noise
        self._drift = None if noise is None else HeadwayDrift(noise, demand.mix, self.config.step_length, seed)
        self._init_counters()
        self._init_zones()
        self._started = True
        self._set_signal("G" * self.config.meter.heads)
        t_setup = time.perf_counter()
        self._warm_up()
        self.timings = {"setup_s": t_setup - t_start, "warmup_s": time.perf_counter() - t_setup}
        self._start_control()

    def _write_run_files(self, seed: int) -> tuple[list[str], DemandParams]:
        """The run's files in the work folder (network, seeded demand, detectors, SUMO configuration) and
        the demand's schedule; the SUMO command line and the seeded demand."""
        cfg = self.config
        if self._own_dir:
            self._tmp = tempfile.TemporaryDirectory(prefix="sumo_plant_")
            self.work_dir = Path(self._tmp.name)
        self.work_dir.mkdir(parents=True, exist_ok=True)
        files = build_network(cfg.network, self.work_dir / "net", netconvert=cfg.netconvert)
        demand = replace(cfg.demand, seed=seed)
        if cfg.driver_draw is not None:  # this run's own drivers, drawn from the population
            from .drivers import run_mix  # lazy: scipy.optimize and numba (calibration.cf_fit) only for plants that draw their drivers  # noqa: PLC0415
            demand = replace(demand, mix=run_mix(cfg.driver_draw, demand.mix, seed))
        routes = write_routes(demand, self.work_dir / "demand.rou.xml", cfg.network.mainline_route())
        self._init_demand(demand, seed)
        scfg = SumoConfig(
            seed=seed,
            step_length=cfg.step_length,
            end=demand.horizon + 3600.0,
            time_to_teleport=cfg.time_to_teleport,
            fcd=cfg.fcd,
            emissions=False,  # fuel and CO2 from the emission edge data below (one evaluation per vehicle)
        )
        additional, det_args = self._write_detectors(demand)
        sumocfg = write_sumocfg(self.work_dir / "run.sumocfg", files.net, [routes], scfg,
                                additional_files=additional, output_dir=self.work_dir / "output")
        binary = find_binary("sumo-gui" if cfg.gui else "sumo")
        gui_args = ["--start", "--quit-on-end"] if cfg.gui else []
        return [binary, "-c", str(sumocfg), *gui_args, *det_args, *cfg.sumo_args], demand

    def _init_demand(self, demand: DemandParams, seed: int) -> None:
        """The seeded demand's schedule (to count the vehicles waiting for insertion) and the inflow
        pulse's own random stream."""
        # scheduled departure times per stream, to count vehicles waiting for insertion (SUMO's
        # pending list also holds vehicles loaded ahead of their departure time)
        # (sorted lists: bisect on a list is ten times cheaper per step than numpy's searchsorted)
        self._scheduled = {k: np.sort(np.round(v[0], 2)).tolist() for k, v in generate_departures(demand).items()}
        self._departed = {"main": 0, "ramp": 0, "pulse": 0}
        self._demand = demand
        # the inflow pulse's own stream: an independent child of the demand's seed (generate_departures
        # draws children 0 and 1)
        self._pulse_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(2,)))
        self._boost: float | None = None
        self.pulse_vehicles = 0
        self._end = demand.horizon

    def _write_detectors(self, demand: DemandParams) -> tuple[list[Path], list[str]]:
        """SUMO's additional files of the run: the emission edge data, the induction loops (``loops``)
        and the cell detectors (a sensing source other than the trajectories); with the SUMO options
        they need."""
        cfg = self.config
        self._emission_file = self.work_dir / "output" / "emissions.xml"
        self.emission_data = self.summary_data = None
        additional = [write_emissions(self.work_dir / "emissions.add.xml", cfg.loop_period or 60.0,
                                      self._emission_file, begin=cfg.warmup)]
        self._loop_file = None
        if cfg.loops:
            self._loop_file = self.work_dir / "output" / "loops.xml"
            additional.append(write_loops(self.work_dir / "loops.add.xml", cfg.network,
                                          cfg.loop_period or 60.0, self._loop_file))
        self._cells = None
        det_args: list[str] = []
        if cfg.sensing.source != "trajectories":
            additional += self._write_cell_detectors(demand)
            det_args = ["--precision", "6"]  # the detectors' totals to 1e-6 in SUMO's output (default: 2 decimals)
        return additional, det_args

    def _init_vehicle_state(self, tc, demand: DemandParams) -> None:
        """The subscribed variables and their readers, the lane table, the per-vehicle arrays, the
        sensing history and the trajectory log (tc: the backend's constants)."""
        cfg = self.config
        # three subscribed variables per vehicle: the lane id gives edge and lane index at once;
        # fuel and CO2 come from SUMO's emission edge data (sumo_net.detectors), not per vehicle
        self._vars = (tc.VAR_LANE_ID, tc.VAR_LANEPOSITION, tc.VAR_SPEED)
        self._getters = (operator.itemgetter(tc.VAR_LANE_ID), operator.itemgetter(tc.VAR_LANEPOSITION, tc.VAR_SPEED))
        self._lanes = LaneTable(self._classify_edge)
        self._sampling = False
        self._exact = cfg.vehicles == "all"
        self._det_only = cfg.sensing.source == "detectors"  # no vehicle read per step
        self.detector_measurements: list[tuple[float, np.ndarray, np.ndarray]] = []  # "both": (t, tts, ttd)
        # the meter's stop line: the junction lanes behind it (one per head) and the edge to the merge
        self._meter_lanes = tuple(f":{netmod.METER_TLS}_0_{i}" for i in range(cfg.meter.heads))
        self._names: dict[str, int] = {}
        n_veh = max(1024, sum(len(v) for v in self._scheduled.values()) + 64)
        for name, fill, dtype, width in _PER_VEHICLE:
            setattr(self, name, np.full((n_veh, *width), fill, dtype))
        self._prev_idx = np.zeros(0, np.intp)
        self._vtype_decel = {vt.id: (vt.decel, vt.emergencyDecel) for vt in demand.mix.types()}
        self._sense: collections.deque = collections.deque()
        self._blocks: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._traj = TrajectoryLog()
        lo, hi = cfg.trajectory_range or (0.0, self.L)
        self._traj_range = (float(lo), float(hi))

    def _init_counters(self) -> None:
        """The clock, the signal, the per-period log, the crossing counts and the bottleneck's count point."""
        cfg = self.config
        self.sumo_time = 0.0
        self._signal = "G" * cfg.meter.heads
        self.log: dict[str, list] = collections.defaultdict(list)
        self._counts = dict(out=0, inn=0, ramp=0, bn=0, out_det=0, inn_det=0)
        # bottleneck discharge counted 100 m into the lane-drop edge (or its middle if shorter)
        self._x_bn = self._offsets[netmod.EDGE_DOWN] + bottleneck_position(cfg.network)

    def _init_zones(self) -> None:
        """The speed-limit zones (the VSL zone before the segment, the gantries' inside it), the edges
        upstream of x = 0, the totals and the signal log."""
        # the VSL zone: its lanes, the limit in force (the network's own until the first command), the
        # time of its last change, and the zone's time spent over the last period (for its density)
        net = self.config.network
        self._zone_lanes = tuple(f"{netmod.EDGE_VSL}_{i}" for i in range(net.lanes)) if net.has_vsl else ()
        self._v_limit = net.speed_mainline if net.has_vsl else math.nan
        self._t_vsl = -math.inf
        self._vsl_changes = 0
        self._rho_zone = math.nan
        self._gantries = tuple(GantryZone(f"gantry{k + 1}", e, x, net.lanes, net.vsl_length, net.speed_mainline)
                               for k, (e, x) in enumerate(zip(net.gantry_edges(), net.gantries)))
        for g in self._gantries:
            self._counts[g.name] = 0  # vehicles crossing the gantry
        self._up_edges = (netmod.EDGE_UP, netmod.EDGE_VSL) if net.has_vsl else (netmod.EDGE_UP,)
        self._totals = new_totals()
        self._signal_log: list[tuple[float, str]] = []
        self._n_running = 0  # vehicles in the network: departed minus arrived

    def _warm_up(self) -> None:
        """The warm-up at the fixed command ``q_warmup``, sampling only its last sensing window (plus two
        steps) unless ``sample_warmup``; without a warm-up the sampling starts at once."""
        cfg = self.config
        if cfg.warmup > 0:
            # no vehicle is sampled before the last sensing window of the warm-up (nothing of the
            # warm-up is recorded; the first measurement at control start needs that window)
            h = cfg.step_length
            lead = max(cfg.sensing.window or 0.0, 60.0) + 2 * h
            quiet = 0.0 if cfg.sample_warmup else math.floor(max(cfg.warmup - lead, 0.0) / h) * h
            if quiet > 0:
                self._advance(cfg.q_warmup, quiet, record=False, sample=False)
            if cfg.warmup - quiet > 1e-9:
                self._advance(cfg.q_warmup, cfg.warmup - quiet, record=False)
        else:
            self._start_sampling()

    def _start_control(self) -> None:
        """Control starts now: plant time 0, the totals cleared (those the sensed mode does not observe: NaN)."""
        self._t0 = self.sumo_time
        self._last_dt = None
        clear_totals(self._totals, exact=self._exact)
        if not self._exact:  # not observed in the sensed mode (see SumoPlantConfig.vehicles)
            self._eb0 = self._sumo_emergency_braking()

    def _write_cell_detectors(self, demand) -> list[Path]:
        """The cell detectors (e2 per vType length, lane and cell) and the front-crossing loops at x = 0 and
        x = L in the same output (``sumo_net.detectors.write_cells``, ``front_loop_rows``), aggregated every
        ``self._cell_period`` s; their readers."""
        cfg = self.config
        net = cfg.network
        h = cfg.step_length
        self._cell_period = interval(cfg.warmup, h, cfg.sensing.window, cfg.loop_period or 60.0, FINE_DT)
        vtypes = [(vt.id, vt.length) for vt in demand.mix.types()]
        out = self.work_dir / "output" / "cells.xml"
        up, up_len = ((netmod.EDGE_VSL, net.vsl_length) if net.has_vsl
                      else (netmod.EDGE_UP, net.buffer_length))
        paths = [write_cells(self.work_dir / "cells.add.xml", net, self.x_edges, vtypes, self._cell_period, out,
                             front=(up, up_len))]
        columns = {cell_detector_id(g, i, j): j for g, _, _ in length_groups(vtypes) for i in range(net.lanes)
                   for j in range(self.x.size)}
        self._cells = CellOutput(out, columns, self.x.size, self._cell_period, h)
        return paths

    @property
    def t(self) -> float:
        """Plant time (s): SUMO time minus the warm-up."""
        return self.sumo_time - self._t0

    @property
    def started(self) -> bool:
        """True once ``reset`` has laid out a run (its logs, trajectories and totals are readable, also
        after ``close``); False before the first reset."""
        return self._started

    @property
    def running(self) -> bool:
        """True while SUMO runs (from its start in ``reset`` until ``close``)."""
        return self._running

    @property
    def t0(self) -> float:
        """SUMO time (s) of control start: the end of the warm-up (0 before the first reset)."""
        return self._t0

    def close(self) -> None:
        """Stop SUMO (idempotent, also after SUMO failed or was closed elsewhere); SUMO's loop output
        is read into ``loop_data``, its emission edge data into ``emission_data`` and its summary output
        into ``summary_data``; a temporary work folder (no work_dir given) is removed."""
        was_running = self._running
        self._running = False
        if was_running and self._ls is not None:
            try:
                self._ls.close()
            except Exception:  # SUMO already gone (crashed or closed elsewhere): nothing to stop
                pass
        if was_running and self._loop_file is not None:
            try:
                self.loop_data = read_loops(self._loop_file)
            except ValueError:
                self.loop_data = None
        if was_running and self._cells is not None:
            self._cells.poll()  # the intervals SUMO wrote before it closed
        if was_running and self._emission_file is not None:
            try:  # SUMO writes the last (partial) interval when it closes
                self.emission_data = read_emissions(self._emission_file)
            except ValueError:
                self.emission_data = None
            try:
                self.summary_data = read_summary(self.work_dir / "output" / "summary.xml")
            except ValueError:
                self.summary_data = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            self.close()
        except Exception:
            pass

    # ----------------------------------------------------------------------------------- stepping
    def _set_signal(self, state: str) -> None:
        self._ls.trafficlight.setRedYellowGreenState(netmod.METER_TLS, state)
        self._signal = state
        self._signal_log.append((self.sumo_time, state))

    def signal_log(self) -> tuple[np.ndarray, np.ndarray]:
        """The meter's signal as driven so far: SUMO times (s) of every change and the state set then
        (it holds from that time on), starting with the initial green at SUMO time 0."""
        t = np.array([e[0] for e in self._signal_log])
        return t, np.array([e[1] for e in self._signal_log], dtype=str)

    def _classify_edge(self, road: str) -> float:
        """Mainline offset of an edge id (x = offset + lane position): mainline edges and their
        internal junction lanes; NaN for anything else (the ramp, before or past the meter)."""
        off = self._offsets.get(road)
        if off is not None:
            return off
        if road.startswith(":"):
            for prefix, x0 in self._internal.items():
                if road.startswith(prefix + "_"):
                    return x0
        return math.nan

    def _sumo_emergency_braking(self) -> float:
        """SUMO's own count of emergency braking since it started (its statistics; NaN if the SUMO
        version does not report it)."""
        try:
            return float(self._ls.simulation.getParameter("", "stats.safety.emergencyBraking"))
        except Exception:  # older SUMO: no such statistic
            return math.nan

    def _waiting(self, stream: str) -> int:
        """Vehicles of a stream whose departure time has come but that SUMO has not inserted yet."""
        due = bisect.bisect_right(self._scheduled[stream], self.sumo_time)
        return max(due - self._departed[stream], 0)

    def _step_period(self, q_out: float, dt: float, q_in: float | None = None, gantries: dict | None = None,
             limits: dict | None = None) -> None:
        """Advance by dt seconds (a whole number of SUMO steps) with the meter realizing q_out (veh/s).

        q_in: commanded inflow at x = 0 (veh/s) for the VSL zone (None: the limit stays as it is). At
        the start of the period the zone's limit becomes ``vsl.speed_limit(q_in, rho_zone)`` (rho_zone:
        the zone's density over the last period) if at least ``vsl.hold`` s have passed since its last
        change; every lane of the zone gets it (libsumo ``lane.setMaxSpeed``). A limit within
        0.1 km/h of the road's own (``speed_mainline``) is the road's own limit (the sign off).

        gantries: {"gantry1": q, ...} the commanded flow (veh/s) across gantries inside the segment, each
        turned into its zone's limit by the same rule; limits: {"inlet": v, "gantry1": v, ...} speed
        limits (m/s) for the zones themselves (``vsl.shown_limit``: clipped, quantised; the same hold).
        A zone takes one kind of command per period."""
        if not self._running:
            raise RuntimeError("SumoPlant._step_period before reset (or after close)")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive (s), got {dt!r}")
        limits = dict(limits or {})
        if (q_in is not None or "inlet" in limits) and not self.config.network.has_vsl:
            raise ValueError("an inflow command needs the network's VSL zone (NetworkParams.vsl_length > 0)")
        if q_in is not None and "inlet" in limits:
            raise ValueError("the inlet zone takes an inflow or a speed limit in one period, not both")
        if q_in is not None:
            self._command_inlet(float(q_in))
        elif "inlet" in limits:
            self._set_inlet_limit(shown_limit(float(limits.pop("inlet")), self.config.vsl))
        limits.pop("inlet", None)
        self._command_gantries(dict(gantries or {}), limits)
        self._q_in_cmd = math.nan if q_in is None else float(q_in)
        if self._boost is not None and self._boost > 1.0:
            self._insert_pulse(float(dt))
        self._advance(float(q_out), float(dt), record=True)

    def set_inflow_boost(self, factor: float | None) -> None:
        """An upstream inflow pulse: from the next step on, until called with None, extra mainline vehicles
        at (factor - 1) times the mainline demand rate of the time (Poisson arrivals by thinning, as the
        demand's own; the truck share of the mix), drawn from the run's seed (an independent child stream
        of the demand's), inserted on the mainline route like the demand's vehicles (departLane,
        departSpeed) with ids pulse.<k>; ``pulse_vehicles`` counts them. factor <= 1 inserts nothing
        (scheduled vehicles are not removed). For ``cosim.loop.InflowPulse``."""
        if not self._running:
            raise RuntimeError("SumoPlant.set_inflow_boost before reset (or after close)")
        if factor is not None and not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"inflow factor must be finite and > 0, got {factor!r}")
        self._boost = None if factor is None else float(factor)

    def _insert_pulse(self, dt: float) -> None:
        """The inflow pulse's vehicles of the next dt seconds, added on the mainline route (ids pulse.<k>)."""
        d = self._demand
        for depart, vtype in pulse_departures(self._pulse_rng, d, self._boost, self.sumo_time, dt,
                                              self.config.step_length):
            self._ls.vehicle.add(f"pulse.{self.pulse_vehicles}", "main", typeID=vtype,
                                 depart=f"{depart:.2f}", departLane=d.mainline_depart_lane,
                                 departSpeed=str(d.depart_speed))
            self.pulse_vehicles += 1

    def _command_inlet(self, q_in: float) -> None:
        """Set the zone's speed limit for the commanded inflow (at most one change per hold time)."""
        p = self.config.vsl
        if self.t < self._t_vsl + p.hold - 1e-9:
            return
        self._set_inlet_limit(speed_limit(q_in, self._rho_zone, p))

    def _set_inlet_limit(self, v: float) -> None:
        """The inlet zone's limit (m/s, as a sign shows it), if its hold time has passed."""
        if self.t < self._t_vsl + self.config.vsl.hold - 1e-9:
            return
        v = sign_limit(v, self.config.network.speed_mainline)
        if abs(v - self._v_limit) > 1e-9:
            set_zone_limit(self._ls.lane, self._zone_lanes, v)
            self._v_limit = v
            self._t_vsl = self.t
            self._vsl_changes += 1

    def _command_gantries(self, flows: dict, limits: dict) -> None:
        """Each gantry's zone limit from its commanded flow (q / rho_zone) or its commanded limit; the same
        hold, quantum and road-limit rule as the inlet zone."""
        check_gantry_names({g.name for g in self._gantries}, flows, limits)
        p, road = self.config.vsl, self.config.network.speed_mainline
        for g in self._gantries:
            q, v = flows.get(g.name), limits.get(g.name)
            if q is not None and v is not None:
                raise ValueError(f"{g.name} takes an inflow or a speed limit in one period, not both")
            g.cmd = math.nan if q is None else float(q)
            if (q is None and v is None) or self.t < g.t_change + p.hold - 1e-9:
                continue
            v = speed_limit(float(q), g.rho, p) if q is not None else shown_limit(float(v), p)
            v = sign_limit(v, road)
            if abs(v - g.v_limit) > 1e-9:
                set_zone_limit(self._ls.lane, g.lanes, v)
                g.v_limit, g.t_change, g.changes = v, self.t, g.changes + 1

    def gantry_speed_limits(self) -> dict[str, list[float]]:
        """The speed limit (m/s) of every lane of every gantry's zone as SUMO holds it; {} without gantries."""
        return {g.name: [float(self._ls.lane.getMaxSpeed(lane)) for lane in g.lanes] for g in self._gantries}

    @property
    def gantry_changes(self) -> dict[str, int]:
        """How many times each gantry's limit was changed since reset."""
        return {g.name: g.changes for g in self._gantries}

    def zone_speed_limits(self) -> list[float]:
        """The speed limit (m/s) of every lane of the VSL zone as SUMO holds it (libsumo
        ``lane.getMaxSpeed``); empty without a zone."""
        return [float(self._ls.lane.getMaxSpeed(lane)) for lane in self._zone_lanes]

    @property
    def vsl_changes(self) -> int:
        """How many times the zone's limit was changed since reset."""
        return self._vsl_changes

    def _advance(self, q_out: float, dt: float, record: bool, sample: bool = True) -> None:
        """dt seconds of SUMO steps at the metering rate of q_out. record: log the period and add to
        the totals; sample: read the subscribed vehicles (sensing, trajectories, crossing counts).
        Without sampling (the early warm-up) only the meter runs: no vehicle is subscribed."""
        cfg = self.config
        h = cfg.step_length
        n = int(round(dt / h))
        if n < 1 or abs(n * h - dt) > 1e-6:
            raise ValueError(f"dt = {dt} s is not a whole number of SUMO steps of {h} s")
        sample = (sample or record) and not self._det_only  # a recorded period needs the samples (or the detectors)
        if sample and not self._sampling:
            self._start_sampling()
        rate = cfg.meter.rate(q_out)
        keep = max(cfg.sensing.window or dt, 60.0) + 2 * h  # sensing history kept (s)
        c0 = dict(self._counts)
        results = self._subscription_results()
        subscribe_new = sample and self._exact  # per-vehicle subscriptions (the sensed mode has one context)
        count_edge = self._ls.edge.getLastStepVehicleNumber
        zone = netmod.EDGE_VSL if self._zone_lanes else None
        queue_sum = 0.0
        override_steps = 0
        zone_sum = 0
        for g in self._gantries:
            g.count = 0
        t_start = self.sumo_time
        for _ in range(n):
            arrived = self._sumo_step(subscribe_new)
            per_head = self._meter_passages()
            seen = self._read_vehicles(results(), record, keep) if sample else None
            # ramp queue: vehicles on the ramp edge plus ramp vehicles not yet inserted (a queue
            # spilled back over the ramp entrance)
            pend_ramp = self._waiting("ramp")
            queue = count_edge(netmod.EDGE_RAMP) + pend_ramp
            if record:
                queue_sum += queue
                self._add_step_totals(seen, arrived, pend_ramp)
            if zone is not None:
                zone_sum += count_edge(zone)
            for g in self._gantries:
                g.count += count_edge(g.edge)
            state = self.meter.advance(h, rate, per_head, queue)
            override_steps += self.meter.override
            if state != self._signal:
                self._set_signal(state)
        self._last_dt = dt
        self._end_period(record, t_start, zone_sum, n)
        if record:
            self._log_period(q_out, rate, dt, c0, queue_sum / n, override_steps / n)

    def _subscription_results(self):
        """The reader of the sampled vehicles' variables (vehicle id -> variables) of one SUMO step."""
        ls = self._ls
        if self._exact:
            return ls.vehicle.getAllSubscriptionResults
        if len(self._pieces) == 1:
            return functools.partial(ls.edge.getContextSubscriptionResults, netmod.EDGE_SEG)
        # one context per edge of the segment (gantries), merged (a vehicle seen by two is one entry)
        return functools.partial(merged_contexts, ls.edge.getContextSubscriptionResults, self._pieces)

    def _sumo_step(self, subscribe_new: bool) -> int:
        """One SUMO step: the clock, the departed vehicles registered (and subscribed, subscribe_new);
        the number of vehicles that arrived in it."""
        ls = self._ls
        ls.simulationStep()
        self.sumo_time = ls.simulation.getTime()
        if self._drift is not None:
            self._drift.update(ls.vehicle)
        departed = ls.simulation.getDepartedIDList()
        arrived = ls.simulation.getArrivedNumber()
        self._n_running += len(departed) - arrived  # = vehicle.getIDCount(), which builds the id list
        for vid in departed:
            self._register(vid)
            if subscribe_new:
                ls.vehicle.subscribe(vid, self._vars)
        return arrived

    def _meter_passages(self) -> list[int]:
        """Ramp vehicles passing the meter's stop line in this step, per signal head (first seen on a
        head's junction lane, or beyond it: then credited to the green head); counted into ``ramp``."""
        names, past = self._names, self._past_meter
        lane_ids = self._ls.lane.getLastStepVehicleIDs
        per_head = [0] * self.config.meter.heads
        for i, lane_id in enumerate(self._meter_lanes):
            for vid in lane_ids(lane_id):
                k = names[vid]
                if not past[k]:
                    past[k] = True
                    per_head[i] += 1
        beyond = 0
        for vid in self._ls.edge.getLastStepVehicleIDs(netmod.EDGE_RAMP_OUT):
            k = names[vid]
            if not past[k]:
                past[k] = True
                beyond += 1
        self._counts["ramp"] += sum(per_head) + beyond
        if beyond:  # jumped the junction lane within one step: the head that was green released it
            green = self._signal.find("G")
            per_head[green if green >= 0 else max(self._signal.find("y"), 0)] += beyond
        return per_head

    def _read_vehicles(self, res: dict, record: bool, keep: float) -> tuple[np.ndarray, ...]:
        """The sampled vehicles of this step (res: vehicle id -> variables): braking events (the exact mode,
        recorded), crossing counts, the sensing history (kept ``keep`` s); the mainline vehicles' (index,
        x, speed, lane)."""
        lanes, names = self._lanes, self._names
        get_lane, get_pos_speed = self._getters
        nv = len(res)
        vals = res.values()
        # one pass per variable (C-level iteration); lanes are classified once per lane id
        code = np.fromiter(map(lanes.__getitem__, map(get_lane, vals)), np.intp, nv)
        pos_speed = np.fromiter(map(get_pos_speed, vals), _PAIR, nv)  # one pass for both
        pos, speed = pos_speed[:, 0], pos_speed[:, 1]
        idx = np.fromiter(map(names.__getitem__, res), np.intp, nv)
        if record and self._exact:
            h = self.config.step_length
            add_braking_events(self._totals, self._braking, idx, (self._prev_v[idx] - speed) / h, self._decel[idx],
                               self._edecel[idx], ~self._is_main[idx], ~self._past_meter[idx])
        if self._exact:
            self._prev_v[idx] = speed
        if record:
            self._totals["emergency_stops"] += self._ls.simulation.getEmergencyStoppingVehiclesNumber()
        m = lanes.main[code]
        im, x, v, lane = idx[m], lanes.offset[code[m]] + pos[m], speed[m], lanes.lane[code[m]]
        self._count_crossings(im, x)
        s = (x >= -50.0) & (x <= self.L + 50.0)
        self._sense.append((self.sumo_time, im[s], x[s], v[s], lane[s]))
        while self._sense and self._sense[0][0] < self.sumo_time - keep:
            self._sense.popleft()
        return im, x, v, lane

    def _count_crossings(self, im: np.ndarray, x: np.ndarray) -> None:
        """The mainline vehicles im at x now: their crossings of x = 0, x = L, the bottleneck's count point
        and every gantry since the previous step; x kept for the next step."""
        L = self.L
        xp = self._prev_x[im]  # NaN for vehicles not on the mainline in the previous step
        self._prev_x[self._prev_idx] = np.nan
        self._prev_x[im] = x
        self._prev_idx = im
        self._counts["out"] += int(np.count_nonzero((xp < L) & (x >= L) & self._is_main[im]))
        self._counts["inn"] += int(np.count_nonzero((xp < 0.0) & (x >= 0.0)))
        self._counts["bn"] += int(np.count_nonzero((xp < self._x_bn) & (x >= self._x_bn)))
        for g in self._gantries:
            self._counts[g.name] += int(np.count_nonzero((xp < g.x) & (x >= g.x)))

    def _add_step_totals(self, seen: tuple[np.ndarray, ...] | None, arrived: int, pend_ramp: int) -> None:
        """One recorded step into the totals and the trajectory log: seen, the sampled mainline vehicles
        (None: the detector mode, whose segment totals come from the cell detectors, ``totals``)."""
        ls, tot = self._ls, self._totals
        h, L = self.config.step_length, self.L
        if seen is not None:
            im, x, v, lane = seen
            lo, hi = self._traj_range
            r = (x >= lo) & (x <= hi)
            self._traj.add(im[r], self.t, x[r], v[r], lane[r])
            g = (x >= 0.0) & (x < L)
            tot["tts_seg"] += np.count_nonzero(g) * h
            tot["ttd_seg"] += float(v[g].sum()) * h
        running = ls.vehicle.getIDCount() if self._exact else self._n_running
        pend_main = self._waiting("main")
        tot["tts_net"] += (running + pend_ramp + pend_main) * h
        tot["arrived"] += arrived
        tot["teleports"] += ls.simulation.getStartingTeleportNumber()
        tot["collisions"] += ls.simulation.getCollidingVehiclesNumber()
        # upstream of x = 0: the buffer (and the zone) plus the mainline vehicles not yet inserted
        tot["tts_up"] += (sum(map(ls.edge.getLastStepVehicleNumber, self._up_edges)) + pend_main) * h

    def _end_period(self, record: bool, t_start: float, zone_sum: int, n: int) -> None:
        """After the n steps of an advance from SUMO time t_start: the front crossings from SUMO's loops
        (cell detectors), the zones' Edie densities (zone_sum: the VSL zone's vehicles summed per step) and
        SUMO's own emergency braking count (the sensed mode)."""
        h = self.config.step_length
        if record and self._cells is not None:  # front crossings at x = 0 and x = L from SUMO's loops
            k_in, k_out = ("inn", "out") if self._det_only else ("inn_det", "out_det")
            self._counts[k_in] += self._cells.crossed("in", t_start, self.sumo_time)
            self._counts[k_out] += self._cells.crossed("out", t_start, self.sumo_time)
        if self._zone_lanes:  # Edie density of the zone over this advance (veh/m, all lanes pooled)
            self._rho_zone = zone_sum * h / (self.config.network.vsl_length * n * h)
        for g in self._gantries:  # the same for every gantry's zone
            g.rho = g.count * h / (g.length * n * h)
        if record and not self._exact:
            self._totals["emergency_braking"] = self._sumo_emergency_braking() - self._eb0

    def _log_period(self, q_out: float, rate: float, dt: float, c0: dict, queue: float, override: float) -> None:
        """The recorded period's log row: commands, the achieved flows from the counts since c0, the mean
        ramp queue and override share, the zones' commands, limits and densities."""
        lg = self.log
        gantries = self._gantries
        exact = self._exact
        lg["t"].append(self.t)
        lg["q_cmd"].append(q_out)
        lg["rate_cmd"].append(rate)
        lg["q_out"].append((self._counts["out"] - c0["out"]) / dt)
        lg["q_in"].append((self._counts["inn"] - c0["inn"]) / dt)
        lg["ramp_flow"].append((self._counts["ramp"] - c0["ramp"]) / dt)
        # the sensed mode does not see the count point: SUMO's loops there give it after close
        lg["q_bottleneck"].append((self._counts["bn"] - c0["bn"]) / dt if exact else math.nan)
        lg["ramp_queue"].append(queue)
        lg["override_share"].append(override)
        lg["main_pending"].append(self._waiting("main"))
        lg["q_in_cmd"].append(getattr(self, "_q_in_cmd", math.nan))
        lg["v_limit"].append(self._v_limit)
        lg["rho_zone"].append(self._rho_zone)
        if gantries:  # per gantry: commanded flow, limit in force, zone density, flow across it
            lg["q_gantries_cmd"].append([g.cmd for g in gantries])
            lg["v_limit_gantries"].append([g.v_limit for g in gantries])
            lg["rho_gantries"].append([g.rho for g in gantries])
            lg["q_gantries"].append([(self._counts[g.name] - c0[g.name]) / dt for g in gantries])
        if self._cells is not None and not self._det_only:  # "both": the front loops beside the plant's counts
            lg["q_out_det"].append((self._counts["out_det"] - c0["out_det"]) / dt)
            lg["q_in_det"].append((self._counts["inn_det"] - c0["inn_det"]) / dt)

    def _register(self, vid: str) -> int:
        """A new vehicle index (departure order) and its per-vehicle state slots."""
        k = len(self._names)
        self._names[vid] = k
        self._departed["ramp" if vid.startswith("ramp") else "pulse" if vid.startswith("pulse") else "main"] += 1
        if k >= self._prev_x.size:  # grow the per-vehicle arrays (amortized doubling)
            grow = self._prev_x.size
            for name, fill, dtype, width in _PER_VEHICLE:
                setattr(self, name, np.concatenate([getattr(self, name), np.full((grow, *width), fill, dtype)]))
        self._is_main[k] = not vid.startswith("ramp")  # the demand's main.* and the inflow pulse's pulse.*
        if self._exact:  # braking thresholds: only the exact mode sees every vehicle's speed
            self._decel[k], self._edecel[k] = self._vtype_decel.get(self._ls.vehicle.getTypeID(vid),
                                                                    (np.inf, np.inf))
        return k

    def _start_sampling(self) -> None:
        """Subscribe every vehicle in the network (the late warm-up switches the sampling on so that
        the first measurement has its full window)."""
        if self.config.vehicles == "sensed":
            for edge in self._pieces:  # seg alone without gantries
                self._ls.edge.subscribeContext(edge, self._ls.constants.CMD_GET_VEHICLE_VARIABLE,
                                               CONTEXT_RANGE, self._vars)
        else:
            for vid in self._ls.vehicle.getIDList():
                self._ls.vehicle.subscribe(vid, self._vars)
        self._sampling = True

    # ----------------------------------------------------------------------------------- sensing
    def sensing_samples(self, window: float | None = None) -> tuple[np.ndarray, ...]:
        """(vehicle index, SUMO time, x, speed, lane) of the samples in the last ``window`` seconds."""
        w = window or self.config.sensing.window or self._last_dt or 60.0
        t_lo = self.sumo_time - w - 1e-9
        rows = [r for r in self._sense if r[0] >= t_lo]
        if not rows:
            return (np.zeros(0, np.int64), np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int16))
        vid = np.concatenate([r[1] for r in rows])
        t = np.concatenate([np.full(r[1].size, r[0]) for r in rows])
        return vid, t, np.concatenate([r[2] for r in rows]), np.concatenate([r[3] for r in rows]), \
            np.concatenate([r[4] for r in rows])

    def edie(self, window: float | None = None, per_lane: bool = False):
        """Edie fields (``calibration.edie.EdieFields``) on the segment cells over the last window."""
        w = window or self.config.sensing.window or self._last_dt or 60.0
        vid, t, x, _, lane = self.sensing_samples(w)
        t_edges = np.array([self.sumo_time - w, self.sumo_time])
        return edie_fields(vid, t, x, self.x_edges, t_edges, lane=lane if per_lane else None)

    def _sliding_edie(self, w: float):
        """Edie fields (pooled) of the window [now - w, now] as a sum of blocks of g SUMO steps, g the
        largest whole number of steps dividing both the window and the last control period; each
        block's totals are computed once from its own samples and kept until the window has slid
        past it (Edie's totals are additive over adjacent time intervals: the segments that cross a
        block edge are split there exactly). A window equal to the control period is one block, as
        computed by ``edie``; so is every measurement before the first period (no period yet)."""
        h = self.config.step_length
        n_w = int(round(w / h))
        dt = self._last_dt
        g = math.gcd(n_w, int(round(dt / h))) if dt and abs(n_w * h - w) < 1e-9 else n_w
        if g >= n_w:
            return self.edie(w)
        now = int(round(self.sumo_time / h))
        start = now - n_w
        tts, ttd = sliding_totals(self._sense, self._blocks, self.x_edges, h, start, now, g)
        return EdieFields(x_edges=self.x_edges, t_edges=np.array([start * h, now * h]), tts=tts[None],
                          ttd=ttd[None])

    def detector_fields(self, w: float):
        """Edie fields (pooled) of the window [now - w, now] from SUMO's cell detectors (the sensing
        sources "detectors" and "both"; ``cosim.sumo.detector_sensing``)."""
        if self._cells is None:
            raise RuntimeError("no cell detectors: SensingParams.source is 'trajectories'")
        lo = max(self.sumo_time - w, 0.0)
        tts, ttd = self._cells.totals(lo, self.sumo_time)
        return EdieFields(x_edges=self.x_edges, t_edges=np.array([self.sumo_time - w, self.sumo_time]),
                          tts=tts[None], ttd=ttd[None])

    def detector_grid(self, T: float, dt: float, partial: bool = False):
        """Edie fields of the cell detectors on cells of dt seconds from control start over T seconds
        (plant time; ``EdieFields`` with t_edges in plant time), e.g. the runner's fine fields. After
        ``close`` too. partial: only the whole cells of T (a run cut short)."""
        if self._cells is None:
            raise RuntimeError("no cell detectors: SensingParams.source is 'trajectories'")
        t_edges = fine_time_edges(T, dt, partial)
        if t_edges is None:
            return no_fields(self.x_edges)
        tts, ttd = self._cells.grid(self._t0, t_edges.size - 1, dt)
        return EdieFields(x_edges=self.x_edges, t_edges=t_edges, tts=tts, ttd=ttd)

    def measure(self) -> Measurement:
        """Edie fields (all lanes pooled) of the last sensing window on the segment's cells."""
        if not self._running:
            raise RuntimeError("SumoPlant.measure before reset (or after close)")
        w = self.config.sensing.window or self._last_dt or 60.0
        if self._det_only:
            f = self.detector_fields(w)
        else:
            f = self._sliding_edie(w)
            if self._cells is not None:  # "both": the detectors' totals of the same window, for comparison
                d = self.detector_fields(w)
                self.detector_measurements.append((self.t, d.tts[0], d.ttd[0]))
        rho = f.density[0]
        q = f.flow[0]
        v = fill_speed(f.speed[0], self.config.network.speed_mainline)
        q_in = self.log["q_in"][-1] if self.log.get("q_in") else float(q[0])
        return Measurement(t=self.t, x=self.x.copy(), rho=rho, v=v, q=q, q_in=float(q_in))

    # ----------------------------------------------------------------------------------- outputs
    def trajectories(self, names: bool = True) -> dict[str, np.ndarray]:
        """Trajectory samples since control start: vehicle_id (str; with names=False the vehicle's
        integer index, its departure order, cheaper to sort), t (s, plant time), x (m along the
        mainline, 0 at the segment start), v (m/s), lane (0 = rightmost mainline lane, -1 = the
        acceleration lane)."""
        vid, t, x, v, lane = self._traj.columns()
        if names:
            table = np.array(sorted(self._names, key=self._names.get), dtype=object)
            vid = table[vid] if vid.size else np.zeros(0, dtype=object)
        return {"vehicle_id": vid, "t": t, "x": x, "v": v, "lane": lane}

    def vehicle_names(self, index: np.ndarray) -> np.ndarray:
        """SUMO vehicle ids of integer vehicle indices (``trajectories(names=False)``)."""
        table = np.array(sorted(self._names, key=self._names.get), dtype=object)
        return table[index] if np.size(index) else np.zeros(0, dtype=object)

    def totals(self) -> dict[str, float]:
        """Since control start: tts_seg (veh s) and ttd_seg (veh m) on the segment, tts_up (veh s: the
        mainline vehicles upstream of x = 0, on the buffer and the VSL zone, plus those waiting for
        insertion), fuel_* (mg) and
        co2_* (mg) from SUMO's emission model on the segment and the whole network, tts_net (veh s,
        including vehicles waiting for insertion), arrived (vehicles that left the network),
        teleports and collisions (SUMO's counts; both 0 in a healthy run), hard_braking and
        emergency_braking (events: a vehicle decelerating beyond its vType's decel, and at its
        emergencyDecel, consecutive steps counted once; emergency_braking_ramp: those of ramp
        vehicles; emergency_braking_meter: those of ramp vehicles not yet past the meter's stop line,
        i.e. braking for the signal), emergency_stops (SUMO's count). ttd_net (veh m): the distance
        travelled by every vehicle in the network, from SUMO's summary output (running vehicles x their
        mean speed per step), the region of SUMO's network-wide counts (collisions; emergency braking
        in the sensed mode).

        The fuel and CO2 totals come from SUMO's emission edge data, which SUMO completes when it
        closes: they are NaN before ``close`` (or if the output is unreadable), and so is ttd_net. The segment is the
        edge ``seg`` with the junction lanes at its start; the network is every edge, ramp included."""
        out = dict(self._totals)
        if self._det_only and self.sumo_time > self._t0:  # the segment's totals from the detectors
            per = self._cell_period
            t_hi = self._t0 + math.floor((self.sumo_time - self._t0) / per + 1e-9) * per  # whole intervals
            tts, ttd = self._cells.totals(self._t0, t_hi)
            out["tts_seg"], out["ttd_seg"] = float(tts.sum()), float(ttd.sum())
        seg_edges = (*self._pieces, *(f":n_{e}" for e in self._pieces))
        out.update(output_totals(self.emission_data, self.summary_data, self._t0, self.sumo_time,
                                 self.config.step_length, seg_edges))
        return out

    @property
    def state(self) -> dict:
        """Logging view: the time, the signal, and the counters."""
        return {"t": self.t, "signal": self._signal, "counts": dict(self._counts)}
