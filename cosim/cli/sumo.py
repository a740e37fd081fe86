"""`cosim sumo`, `cosim sumo-compare`, `cosim sumo-calibrate`."""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import cosim.cli.guard as guard
from cosim.controllers import controller_names, controllers_in, unknown_controller
from cosim.study.sumo_compare import (DEFAULT_CONTROLLERS, DEFAULT_DT, DEFAULT_T, HORIZON_T_F, aggregate, compare,
                                      default_controllers, default_horizon, design_scenario, format_paired_table,
                                      format_table, meter_overrides, plant_config, run_case, write_report)
from cosim.study.cluster import probe_scheduler
from cosim.study.seed_sets import MAX_SEED, SEED_SETS, parse_seeds, seed_set
from cosim.study.sumo_frontier import format_frontier, frontier, grid_points, load_grid
from cosim.study.sumo_realism import realism_one_seed, realism_seeds
from cosim.sumo.backend import SumoStartError
from cosim.sumo.calibrate_segment import calibrate_segment
from cosim.sumo.config import SensingParams, SumoPlantConfig, ramp_warnings
from cosim.sumo.identify import (IDENTIFIED_CALIBRATION, IdentifyParams, identified_values, identify,
                                 write_identified_calibration)
from cosim.sumo.metering import MeterParams
from cosim.sumo.realism import EVENT_KEYS, I80_WINDOW, RATIO_KEYS, STAT_KEYS, SUMO_WINDOW_LENGTH, i80_stats
from cosim.sumo.scenarios import DEFAULT_SCENARIO, load_sumo_scenario, scenario_calibration, scenario_name
from models.jsonio import dumps, write_json
from sumo_net.network import find_binary

MAX_DURATION = 86400.0  # s: one day of SUMO time is the longest horizon a command accepts


def check_dt(dt: float | None) -> None:
    if dt is not None and not (math.isfinite(dt) and dt > 0 and abs(dt / 0.5 - round(dt / 0.5)) < 1e-9):
        raise ValueError(f"--dt {dt:g}: must be a positive multiple of the SUMO step 0.5 s")


def check_duration(value: float | None, option: str = "--duration", dt: float | None = None,
                   what: str = "the controlled horizon after the warm-up") -> None:
    """Refuse a non-finite, non-positive or absurd horizon (s), or one shorter than the control period."""
    if value is None:
        return
    if not (math.isfinite(value) and 0.0 < value <= MAX_DURATION):
        raise ValueError(f"{option} {value:g}: {what} must be in (0, {MAX_DURATION:g}] s")
    if dt is not None:
        check_dt(dt)
        if value < dt:
            raise ValueError(f"{option} {value:g} s: shorter than the control period --dt {dt:g} s")
        n = round(value / dt)
        if abs(n * dt - value) > 1e-6 * max(value, 1.0):
            raise ValueError(f"{option} {value:g} s: not a whole number of control periods --dt {dt:g} s "
                             f"(e.g. {n * dt:g} s)")


def check_seed(value: int, option: str = "--seed") -> None:
    if not 0 <= value <= MAX_SEED:
        raise ValueError(f"{option} {value}: a seed must be an integer in [0, {MAX_SEED}] (SUMO's --seed)")


def check_count(value: int | None, option: str, what: str, lo: int = 1) -> None:
    if value is not None and value < lo:
        raise ValueError(f"{option} {value}: {what} must be a whole number >= {lo}")


def check_scenario(value: str) -> None:
    """--scenario: a preset or a scenario file whose plant config is valid (before its calibration is looked up)."""
    load_sumo_scenario(value)


def check_calibration(value: str | None) -> None:
    """--calibration: 'fd', 'identified' or an existing calibration .json (its contents are checked where
    the design model is built, before SUMO starts)."""
    if value is None or value in ("fd", "identified"):
        return
    p = Path(value)
    if p.is_dir():
        raise ValueError(f"--calibration {value}: is a directory, not a calibration .json ('fd', 'identified' or a file)")
    if not p.is_file():
        raise FileNotFoundError(f"--calibration {value}: no such file (give 'fd', 'identified' or a calibration .json)")




DEFAULT_SEEDS = "1-5"  # sumo-compare's and sumo-frontier's seeds without --seeds or --seed-set
SEED_SET_HELP = ("a named seed set instead of --seeds: development (seeds 1-20: choose and tune there) or evaluation "
                 "(1001-1040: the headline of a frozen design); docs/sumo.md 'Evaluation protocol'")


def seeds_of(args) -> list[int]:
    """The seeds of --seeds or --seed-set (one of them; default DEFAULT_SEEDS)."""
    if args.seed_set is not None and args.seeds is not None:
        raise ValueError(f"--seed-set {args.seed_set} and --seeds {args.seeds}: give one of them")
    if args.seed_set is not None:
        return seed_set(args.seed_set)
    return parse_seeds(DEFAULT_SEEDS if args.seeds is None else args.seeds)




YES_HELP = ("start without asking when the plan (printed first) exceeds 200 runs or 2 h; without a terminal "
            "the command goes on anyway and says so")
SENSING_HELP = ("where the cells' Edie fields come from: the vehicles near the segment read every SUMO step "
                "(trajectories) or SUMO's lane-area detectors per cell (detectors: no vehicle read per step; needs "
                "--vehicles sensed; no trajectories; docs/sumo.md 'Sensing by SUMO's detectors')")
SCENARIO_HELP = ("SUMO scenario: a preset name (sumo-ngsim-idm-hier, the default: IDM drivers drawn from the population "
                 "fitted on I-80 trajectories; sumo-ngsim-idm; sumo-ngsim-idm-hov; sumo-ngsim-i80 (W99); sumo-ngsim-4l; sumo-ngsim-4l-dense; sumo-ngsim; sumo-strong-waves; -vsl variants with a "
                 "speed-limit zone, -gantries with gantries along the segment; cosim list) "
                 "or a scenario .json file")


def register(sub) -> None:
    """The SUMO sub-commands on the CLI's sub-parsers."""
    _add_sumo(sub)
    _add_compare(sub)
    _add_frontier(sub)
    _add_calibrate(sub)
    _add_identify(sub)
    _add_realism(sub)


def _add_sumo(sub) -> None:
    """``cosim sumo``: one controller in closed loop."""
    p = sub.add_parser("sumo", help="one controller in closed loop with the SUMO freeway (ramp meter)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--controller", default="backstepping", help="controller name (`cosim list` shows them; default backstepping)")
    p.add_argument("--duration", type=float, default=DEFAULT_T, help="controlled horizon after warm-up (s)")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help="control period (s)")
    p.add_argument("--window", type=float, default=None,
                   help="Edie sensing window ending at each measurement (s, in (0, warm-up]; default: the control "
                        "period), e.g. --dt 5 --window 30 for a sliding 30 s window updated every 5 s")
    p.add_argument("--vehicles", default="sensed", choices=("sensed", "all"),
                   help="vehicles read every SUMO step: those near the segment (fast, default) or all of them "
                        "(exact per-vehicle mode: network-wide braking events)")
    p.add_argument("--sensing", default=None, choices=("trajectories", "detectors"),
                   help=SENSING_HELP + "; default: detectors with --vehicles sensed (no trajectories are kept), "
                   "trajectories with --vehicles all")
    p.add_argument("--seed", type=int, default=1, help="seed of the demand draw and of SUMO (default 1)")
    p.add_argument("--calibration", default=None,
                   help="design model: a calibration .json, 'fd' (default: the shipped FD calibration) or 'identified'")
    p.add_argument("--backend", default="libsumo", choices=("libsumo", "traci"),
                   help="SUMO client: libsumo in this process (fast) or traci over a socket")
    p.add_argument("--gui", action="store_true", help="run sumo-gui in the loop (traci; needs a display)")
    p.add_argument("--queue-max", type=int, default=None,
                   help="spill-back limit: meter at r_max while the ramp queue reaches this many vehicles (default: none)")
    p.add_argument("--cars-per-green", type=int, default=1, choices=(1, 2), help="2: bulk metering")
    p.add_argument("--ramp-lanes", type=int, default=1, choices=(1, 2), help="2: two-lane meter, one signal head per lane")
    p.add_argument("--amber", type=float, default=0.0, help="amber after each green (s, 0-10; default 0)")
    p.add_argument("--r-max", type=float, default=None,
                   help="highest metering rate (veh/h; default 900); the controllers' outflow range is [C - r_max, C - r_min]")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="output folder (default out/sumo-CONTROLLER)")
    p.set_defaults(func=cmd_sumo)


def _add_compare(sub) -> None:
    """``cosim sumo-compare``: controllers over several seeds."""
    p = sub.add_parser("sumo-compare", help="controllers on SUMO over several seeds: table with means and spreads")
    p.add_argument("--controllers", default=None,
                   help=f"comma-separated controllers (default {','.join(DEFAULT_CONTROLLERS)}, without those that do "
                        f"not apply to the scenario, and on a scenario with a speed-limit zone also "
                        f"{','.join(controllers_in('sumo-vsl', 'sumo'))}); "
                        "open-loop is the paired baseline")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--seeds", default=None, help=f"seeds, ranges and lists (e.g. 1-20 or 1,3,7; default {DEFAULT_SEEDS}); "
                   "the same for every controller (paired comparison)")
    p.add_argument("--seed-set", default=None, choices=tuple(SEED_SETS), help=SEED_SET_HELP)
    p.add_argument("--duration", type=float, default=None,
                   help=f"controlled horizon after warm-up (s); default {HORIZON_T_F:g} t_F of the design model")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help=f"control period (s, default {DEFAULT_DT:g})")
    p.add_argument("--window", type=float, default=None,
                   help="Edie sensing window (s; default the control period), sliding when longer than --dt")
    p.add_argument("--workers", type=int, default=2, help="Dask process workers of a local cluster (SUMO runs at a time)")
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler (instead of --workers)")
    p.add_argument("--bootstrap", type=int, default=0,
                   help="also a percentile bootstrap interval of the paired means with this many resamples (>= 100)")
    p.add_argument("--queue-max", type=int, default=None, help="spill-back limit of the meter (vehicles; default: none)")
    p.add_argument("--vehicles", default=None, choices=("sensed", "all"),
                   help="vehicles read every SUMO step: all (default here: the table's braking events; sensed with "
                        "--sensing detectors) or only those near the segment (faster; no hard braking, no ramp share)")
    p.add_argument("--sensing", default="trajectories", choices=("trajectories", "detectors"),
                   help=SENSING_HELP + " (default here: trajectories, which --vehicles all needs)")
    p.add_argument("--calibration", default=None, help="design model: a calibration .json, 'fd' (default) or 'identified'")
    p.add_argument("--no-resume", action="store_true", help="recompute runs already in --out")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="default out/sumo-compare")
    p.add_argument("--yes", action="store_true", help=YES_HELP)
    p.set_defaults(func=cmd_compare)


def _add_frontier(sub) -> None:
    """``cosim sumo-frontier``: the paired protocol over a grid of knobs."""
    p = sub.add_parser("sumo-frontier", help="the paired protocol (fixed-rate meter vs one controller) over a grid "
                       "of plant/controller knobs (r_max, dt, W99 cc2) given in a TOML/JSON file")
    p.add_argument("--grid", required=True, help="TOML or JSON file with a [grid] table of lists: r_max_veh_h, dt_s, window_s, cc2_m, vsl_min_kmh, gantry_spacing_m, ramp_demand_veh_h")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--controller", default="backstepping", help="controller name (`cosim list` shows them; default backstepping)")
    p.add_argument("--seeds", default=None,
                   help=f"seeds, ranges and lists (e.g. 1-10; default {DEFAULT_SEEDS}), the same at every point")
    p.add_argument("--seed-set", default=None, choices=tuple(SEED_SETS), help=SEED_SET_HELP)
    p.add_argument("--duration", type=float, default=None,
                   help=f"controlled horizon after warm-up (s); default {HORIZON_T_F:g} t_F of the design model")
    p.add_argument("--workers", type=int, default=2, help="Dask process workers of a local cluster")
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler")
    p.add_argument("--calibration", default=None, help="design model: a calibration .json, 'fd' (default: the scenario's) or 'identified'")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="default out/sumo-frontier")
    p.add_argument("--yes", action="store_true", help=YES_HELP)
    p.set_defaults(func=cmd_frontier)


def _add_calibrate(sub) -> None:
    """``cosim sumo-calibrate``: the segment's FD."""
    p = sub.add_parser("sumo-calibrate", help="calibrate the SUMO segment's FD from its own open-loop trajectories")
    p.add_argument("--seed", type=int, default=0, help="seed of the demand draw and of SUMO (default 0)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--duration", type=float, default=1800.0, help="recorded open loop after the warm-up (s, default 1800)")
    p.add_argument("--out", default=None,
                   help="folder for <scenario>_calibration.json (default out/sumo-calibrate)")
    p.add_argument("--install", action="store_true",
                   help="write the scenario's shipped design calibration beside its preset instead (what "
                        "`--calibration fd` and every SUMO command read by default)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_calibrate)


def _add_identify(sub) -> None:
    """``cosim sumo-identify``: the design model from outflow steps."""
    p = sub.add_parser("sumo-identify", help="identify the design model (lambda1, lambda2, tau) from outflow steps on SUMO")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--seeds", default="1-5", help="seeds of the step experiments, ranges and lists (default 1-5)")
    p.add_argument("--dq", type=float, default=0.10, help="step of the commanded outflow (veh/s)")
    p.add_argument("--install", "--ship", dest="install", action="store_true",
                   help="also replace the shipped identified design model (cosim/sumo/identified_calibration.json)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="folder for identify.json and identified_calibration.json "
                                                "(default out/sumo-identify)")
    p.set_defaults(func=cmd_identify)


def _add_realism(sub) -> None:
    """``cosim sumo-realism``: stop-and-go statistics against I-80."""
    p = sub.add_parser("sumo-realism", help="stop-and-go statistics of a SUMO scenario's open loop against NGSIM I-80")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--seed", type=int, default=None, help="one seed of the demand draw and of SUMO (one seed says little)")
    p.add_argument("--seeds", default=None,
                   help=f"several seeds (default {REALISM_SEEDS}): every ratio's median, range and seeds in [0.8, 1.25]; "
                        "`ratios` are the medians (docs/sumo.md 'Seed to seed')")
    p.add_argument("--workers", type=int, default=2, help="seeds run at a time, each in its own process (default 2)")
    p.add_argument("--duration", type=float, default=1000.0, help="open loop after the warm-up (s, 200-7200; I-80: 1000)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="folder for realism.json")
    p.add_argument("--yes", action="store_true", help=YES_HELP)
    p.set_defaults(func=cmd_realism)


def cmd_sumo(args) -> int:
    if args.controller not in controller_names():
        raise unknown_controller(args.controller, "--controller")
    out = Path(args.out or f"out/sumo-{args.controller}")
    case = out / "runs" / f"{args.controller}_seed{args.seed}"

    check_seed(args.seed)
    check_duration(args.duration, dt=args.dt)
    check_scenario(args.scenario)
    check_count(args.queue_max, "--queue-max", "the spill-back limit (vehicles)")
    check_calibration(args.calibration)
    plant = {"backend": args.backend}
    if args.gui:
        plant = _gui()
    if args.r_max is not None and not (0.0 < args.r_max <= 3600.0):
        raise ValueError(f"--r-max {args.r_max}: the highest metering rate must be in (0, 3600] veh/h")
    if not (0.0 <= args.amber <= 10.0):
        raise ValueError(f"--amber {args.amber}: must be in [0, 10] s")

    m = MeterParams()
    r_max = m.r_max * 3600.0 if args.r_max is None else args.r_max
    bound = 3600.0 * args.ramp_lanes * args.cars_per_green / (m.min_red + args.amber)
    if r_max > bound + 1e-6:
        raise ValueError(f"--r-max {r_max:g} veh/h: with --amber {args.amber:g} s, --cars-per-green {args.cars_per_green} "
                         f"and --ramp-lanes {args.ramp_lanes} the meter's shortest cycle allows at most {bound:.0f} veh/h")
    plant.update(meter_overrides(args.queue_max, args.cars_per_green, args.ramp_lanes, args.amber,
                                 None if args.r_max is None else r_max / 3600.0))
    sensing = args.sensing  # default: no trajectories are kept, so SUMO's detectors aggregate the cells
    if sensing is None:  # (the cell detectors sit on the one edge seg: a network with gantries senses by trajectories)
        gantries = load_sumo_scenario(args.scenario).network.has_gantries
        sensing = "detectors" if args.vehicles == "sensed" and not gantries else "trajectories"
    plant.update(sensing_overrides(args.window, args.vehicles, args.dt, sensing))
    config = plant_config(args.scenario, **plant)
    for w in ramp_warnings(config):
        print(w, file=sys.stderr)
    try:
        res = run_case(args.controller, args.seed, args.duration, args.dt, str(case), args.calibration,
                       plant=plant, scenario=args.scenario)
    except KeyboardInterrupt as e:
        raise KeyboardInterrupt(_sumo_interrupted(e, case, args.duration)) from None
    rep = {"scenario": args.scenario, "T_s": args.duration, "dt_s": args.dt, "seeds": [args.seed], "controllers": [args.controller],
           "errors": {}, "table": []}

    rep["table"] = aggregate([res.summary], [args.controller])
    report = write_report(rep, out)
    s = res.summary
    s["report"] = str(report)
    for w in ramp_warnings(config, s)[len(ramp_warnings(config)):]:
        print(w, file=sys.stderr)
    if args.json:
        print(dumps(s))
    else:
        print(f"SUMO {args.controller}, seed {args.seed}, {args.duration:g} s: speed std {s['speed_std'] * 3.6:.2f} km/h, "
              f"waves/cell {s['waves_per_cell']:.2f}, TTT incl. ramp queue {s['ttt_net_veh_h']:.1f} veh h, "
              f"throughput {s['throughput_veh_h']:.0f} veh/h, ramp queue max {s['ramp_queue_max']:.0f}, "
              f"RTF {s['rtf']:.0f}; report {report}")
    return 0


def _sumo_interrupted(e: KeyboardInterrupt, case: Path, T: float) -> str:
    """What an interrupted `cosim sumo` kept: the completed control periods (saved by run_sumo as a
    partial result, complete: false) or nothing (interrupted before control started)."""
    partial = getattr(e, "partial", None)
    if partial is None:
        return (f"interrupted before control started; nothing was kept (SUMO's input files in {case} are "
                "rewritten by the next run); run the command again to start over")
    done = partial.meta.get("T_done", 0.0)
    return (f"interrupted at t = {done:g} of {T:g} s of control; the completed periods are kept in {case} "
            "(sumo_result.json/.npz, marked complete: false; no report.md); a run does not resume: run the command "
            "again to start over")


def _i80_where() -> str:
    w = I80_WINDOW
    return f"{w.x0:g}-{w.x1:g} m, {w.t1 - w.t0:g} s"


def sensing_overrides(window: float | None, vehicles: str = "sensed", dt: float | None = None,
                      source: str = "trajectories") -> dict:
    """Plant overrides for the sensing window (s; None: the control period), the vehicle mode and the
    sensing source (``SensingParams.source``), after checking the window against the warm-up (the
    first measurement's window lies in it) and the source against the vehicle mode."""
    check_dt(dt)
    out: dict = {"vehicles": vehicles}
    if window is not None:
        warmup = SumoPlantConfig().warmup
        if not (math.isfinite(window) and 0 < window <= warmup):
            raise ValueError(f"--window {window:g}: must be in (0, {warmup:g}] s (at most the warm-up)")
        out["sensing"] = SensingParams(window=float(window))
    if source != "trajectories":
        if vehicles != "sensed":
            raise ValueError(f"--sensing {source} reads no vehicle per step: it needs --vehicles sensed, got {vehicles}")
        out["sensing"] = SensingParams(window=None if window is None else float(window), source=source)
    return out


def _gui() -> dict:
    """Plant options for sumo-gui in the loop, after checking that a display and sumo-gui exist."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ValueError("--gui needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set)")
    find_binary("sumo-gui")  # FileNotFoundError naming the binary if it is missing
    return {"backend": "traci", "gui": True}


def cmd_compare(args) -> int:
    check_scenario(args.scenario)
    names = ([n.strip() for n in args.controllers.split(",") if n.strip()] if args.controllers is not None
             else default_controllers(load_sumo_scenario(args.scenario)))
    if not names:
        raise ValueError(f"--controllers {args.controllers!r}: name at least one controller")
    seeds = seeds_of(args)
    if args.bootstrap and args.bootstrap < 100:
        raise ValueError(f"--bootstrap {args.bootstrap}: need 0 (none) or >= 100 resamples")
    check_duration(args.duration, dt=args.dt)
    check_count(args.queue_max, "--queue-max", "the spill-back limit (vehicles)")
    if args.scheduler is None:
        check_count(args.workers, "--workers", "the number of local SUMO processes")
    check_calibration(args.calibration)
    out = Path(args.out or "out/sumo-compare")
    on_start = _plan_sumo(args, len(names) * len(seeds), args.duration)
    if args.vehicles is None:  # all (the table's braking events), or sensed where the detectors sense
        args.vehicles = "sensed" if args.sensing == "detectors" else "all"
    rep = compare(names, seeds, out, T=args.duration, dt=args.dt, workers=args.workers,
                  skip_inapplicable=args.controllers is None,
                  calibration=args.calibration, resume=not args.no_resume, progress=not args.json,
                  queue_max=args.queue_max, scheduler=args.scheduler, n_boot=args.bootstrap,
                  vehicles=args.vehicles, scenario=args.scenario, on_start=on_start,
                  plant={k: v for k, v in sensing_overrides(args.window, args.vehicles, args.dt, args.sensing).items()
                         if k != "vehicles"})
    refused_by_sumo(rep)
    report = write_report(rep, out)
    rep["report"] = str(report)
    if args.json:
        print(dumps(rep))
    else:
        print(format_paired_table(rep) + "\n")
        print(format_table(rep))
        print(f"report: {report}")
    for case, error in rep["errors"].items():  # also in the report and compare.json
        print(f"cosim sumo-compare: {case} failed: {error}", file=sys.stderr)
    if rep.get("interrupted"):
        return 130
    return 0 if not rep["errors"] else 1



def _plan_sumo(args, runs: int, T: float | None):
    """Cap --workers by the machine (args.workers changed) and return what prints the cap and the plan
    of `runs` SUMO runs of T s of control each (None: the default horizon of the design model) after
    the warm-up, less those already in --out (guard.plan): called by compare once every input is
    accepted and the reused runs are known, before any run."""
    tell = None
    if args.scheduler is None:
        args.workers, tell = guard.cap_workers(args.workers, args.command, say=False)

    def start(reused: int = 0) -> None:
        if args.scheduler is not None:
            probe_scheduler(args.scheduler)  # before the plan: a wrong address is then the one line
        if tell:
            tell()
        horizon = T if T is not None else default_horizon(design_scenario(args.calibration, args.scenario),
                                                          getattr(args, "dt", DEFAULT_DT))
        per_run, basis = guard.sumo_run_s(SumoPlantConfig().warmup, horizon)
        if reused:
            basis += f"; {reused} of the {runs} runs are already in --out and reused"
        guard.plan(args.command, runs - reused, per_run, 1 if args.scheduler else args.workers, args.yes, args.json,
                   basis)

    return start


def refused_by_sumo(rep: dict) -> None:
    """A comparison none of whose runs started because SUMO refused the scenario: one SumoStartError
    (one line, exit 2) instead of a failed run per case."""
    errs = list(rep["errors"].values())
    if errs and not rep["ran"] and not rep["reused"] and all(e.startswith("SumoStartError: ") for e in errs):
        reason = errs[0].removeprefix("SumoStartError: ")
        raise SumoStartError(reason if "is not installed" in reason else f"SUMO failed to start: {reason}")


def cmd_frontier(args) -> int:
    if args.controller not in controller_names():
        raise unknown_controller(args.controller, "--controller")
    check_duration(args.duration)
    if args.scheduler is None:
        check_count(args.workers, "--workers", "the number of local SUMO processes")
    check_calibration(args.calibration)
    check_scenario(args.scenario)
    grid = load_grid(args.grid)
    seeds = seeds_of(args)
    if len(seeds) < 2:
        raise ValueError(f"--seeds {args.seeds!r}: need at least 2 seeds for the paired intervals")
    out = Path(args.out or "out/sumo-frontier")
    on_start = _plan_sumo(args, 2 * len(grid_points(grid)) * len(seeds), args.duration)
    rep = frontier(args.controller, grid, seeds, out, T=args.duration, workers=args.workers,
                   scheduler=args.scheduler, calibration=args.calibration, progress=not args.json,
                   scenario=args.scenario, on_start=on_start)
    if args.json:
        print(dumps(rep))
    else:
        print(format_frontier(rep))
        print(f"table: {out / 'frontier.md'}")
    return 130 if rep["interrupted"] else 0


def cmd_calibrate(args) -> int:
    check_seed(args.seed)
    check_duration(args.duration, what="the recorded open loop after the warm-up")
    config = load_sumo_scenario(args.scenario)
    if args.install and args.out:
        raise ValueError("--install writes the scenario's shipped calibration (cosim/sumo/presets); leave --out out")
    if args.install:
        out = scenario_calibration(args.scenario)
    else:
        out = Path(args.out or "out/sumo-calibrate") / scenario_calibration(args.scenario).name
    res = calibrate_segment(config, seed=args.seed, T=args.duration, out=out)
    s = {**res.summary(), "written": str(out)}
    print(dumps(s) if args.json else dumps(s, indent=1))
    return 0


def cmd_identify(args) -> int:
    seeds = parse_seeds(args.seeds)
    if not (0.0 < abs(args.dq) <= 0.3):
        raise ValueError(f"--dq {args.dq}: the step must be non-zero and at most 0.3 veh/s (1080 veh/h) in size")
    params = IdentifyParams(seeds=tuple(seeds), dq=args.dq)
    out = Path(args.out or "out/sumo-identify")

    res = identify(load_sumo_scenario(args.scenario), params, progress=None if args.json else print)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "identify.json", res, indent=1)
    written = [str(write_identified_calibration(res, out / "identified_calibration.json"))]
    if args.install:
        written.append(str(write_identified_calibration(res, IDENTIFIED_CALIBRATION)))
    keys = ("lambda1", "lambda1_interval", "lambda2_front", "lambda2_front_interval", "lambda2", "lambda2_interval",
            "tau", "tau_interval", "tau_within_10pct_cost", "fit_rms_residual", "fit_rms_data", "outflow_response")
    s = {**{k: res[k] for k in keys}, "design_values": identified_values(res), "written": written}
    for k in ("lambda1_interval", "lambda2_front_interval", "lambda2_interval", "tau_interval"):
        s[k] = {kk: s[k][kk] for kk in ("mean", "sd", "ci95", "n")}
    print(dumps(s) if args.json else dumps(s, indent=1))
    return 0


REALISM_SEEDS = "0-19"  # sumo-realism's default: medians over 20 seeds (one seed says little: docs/sumo.md)


def cmd_realism(args) -> int:
    """Realism statistics (cosim.sumo.realism) of I-80 and of the scenario's open loop, and their ratios:
    the medians over ``REALISM_SEEDS`` unless --seed or --seeds says otherwise."""
    if args.seed is not None and args.seeds is not None:
        raise ValueError(f"--seed {args.seed} and --seeds {args.seeds}: give one of them")
    if not 1 <= args.workers <= 64:
        raise ValueError(f"--workers {args.workers}: must be in [1, 64]")
    seeds_text = REALISM_SEEDS if args.seed is None and args.seeds is None else args.seeds
    seeds = parse_seeds(seeds_text) if seeds_text is not None else None
    seed = 0 if args.seed is None else args.seed
    for sd in seeds or [seed]:
        check_seed(sd)
    if not (math.isfinite(args.duration) and 200.0 <= args.duration <= 7200.0 and args.duration % 20.0 == 0):
        raise ValueError(f"--duration {args.duration:g}: must be a multiple of 20 s in [200, 7200] s")
    config = load_sumo_scenario(args.scenario)
    args.workers = guard.cap_workers(args.workers, args.command)
    per_run, basis = guard.sumo_run_s(config.warmup, args.duration)
    guard.plan(args.command, len(seeds or [seed]), per_run, args.workers, args.yes, args.json, basis)
    name = scenario_name(args.scenario)
    real = i80_stats()
    if seeds is not None:
        return _realism_seeds(args, config, name, real, seeds, seeds_text)
    rep = realism_one_seed(config, name, real, seed, args.duration, args.out)
    model = rep["sumo"]
    if args.json:
        print(dumps(rep))
        return 0
    print(f"realism: {name} (seed {seed}, {args.duration:g} s open loop, {SUMO_WINDOW_LENGTH:g} m windows at x = "
          + ", ".join(f"{w['window']['x0']:g}-{w['window']['x1']:g}" for w in model["spots"])
          + f" m, medians) vs NGSIM I-80 ({_i80_where()})")
    print(f"{'statistic':32s} {'I-80':>10s} {'SUMO':>10s} {'ratio':>7s}  target")
    for k in (*RATIO_KEYS, *EVENT_KEYS):
        print(f"{k:32s} {_num(real[k])} {_num(model[k])} {_num(rep['ratios'].get(k), 7, 2)}  {_target_text(rep, k)}")
    print(f"all eight in [0.8, 1.25]: {rep['all_within_20pct']}; all targets met: {rep['all_within_targets']}")
    print(f"period by the first autocorrelation peak (a second period figure, not compared): I-80 "
          f"{real['period_acf_s']:.0f} s, SUMO {model['period_acf_s']:.0f} s")
    print(f"segment end (last 100 m) mean speed {model['end_speed_kmh']:.1f} km/h, outflow {model['outflow_veh_h']:.0f} veh/h")
    return 0


def _num(v, width: int = 10, digits: int = 4) -> str:
    """A statistic for the realism tables ('-' when not available)."""
    if v is None or not math.isfinite(v):
        return f"{'-':>{width}s}"
    return f"{v:{width}.{digits}g}"


def _target_text(rep: dict, k: str) -> str:
    """'ratio in [a, b] pass', 'value in [a, b] FAIL' or '' (a statistic without target)."""
    t = rep["targets"].get(k)
    if t is None:
        return ""
    lo, hi = t["range"]
    return f"{t['kind']} in [{lo:g}, {hi:g}] {'pass' if t['pass'] else 'FAIL'}"


def _realism_seeds(args, config, name: str, real: dict, seeds: list[int], seeds_text: str) -> int:
    """``cosim sumo-realism --seeds``: the many-seed study (``cosim.study.sumo_realism.realism_seeds``:
    resumable from OUT/realism.json, ``--workers`` seeds at a time) and its table; Ctrl-C says what was kept."""
    rep = realism_seeds(config, name, real, seeds, args.duration, args.workers, args.out)
    if args.json:
        print(dumps(rep))
        return 0
    print(f"realism: {name}, seeds {seeds_text} ({len(seeds)}), {args.duration:g} s open loop each, vs NGSIM I-80 "
          f"({_i80_where()}): ratio SUMO / I-80")
    print(f"{'statistic':32s} {'I-80':>10s} {'SUMO':>10s} {'ratio':>7s} {'95 % CI':>15s} {'min':>7s} {'max':>7s} "
          f"{'in band':>7s}  target")
    conf = rep.get("target_confidence", {})
    for k in (*RATIO_KEYS, *EVENT_KEYS):
        sp = rep["spread"].get(k, {})
        band = f"{sp['in_range']:>3d} of {len(seeds)}" if k in STAT_KEYS else ""
        lo, hi = sp.get("median_ci95", (math.nan, math.nan))
        ci = f"{lo:.3g}-{hi:.3g}" if math.isfinite(lo) else "-"
        where = f" (interval {conf[k]})" if k in conf else ""
        print(f"{k:32s} {_num(real[k])} {_num(rep['sumo'][k])} {_num(sp.get('median'), 7, 3)} {ci:>15s} "
              f"{_num(sp.get('min'), 7, 3)} {_num(sp.get('max'), 7, 3)} {band:>8s}  {_target_text(rep, k)}{where}")
    print(f"SUMO: medians over the seeds (events: pooled, {rep['sumo']['emergency_braking']:.0f} emergency brakings and "
          f"{rep['sumo']['collisions']:.0f} collisions in {rep['sumo']['veh_km_net']:.0f} veh-km of the network); "
          "ratio: the median of the seeds' ratios, 95 % CI its bootstrap interval over the seeds (interval inside / "
          "outside / straddles: the band); in band: seeds with the ratio in [0.8, 1.25] (the eight)")
    print(f"seeds with all eight in [0.8, 1.25]: {rep['seeds_all_within_20pct']} of {len(seeds)}; all eight medians "
          f"in [0.8, 1.25]: {rep['all_within_20pct']}; all targets met: {rep['all_within_targets']}")
    return 0
