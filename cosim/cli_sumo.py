"""`cosim sumo`, `cosim sumo-compare`, `cosim sumo-calibrate`."""

from __future__ import annotations

import json
from pathlib import Path


def _seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            a, b = part.split("-", 1)
            lo, hi = int(a), int(b)
            if hi < lo:
                raise ValueError(f"--seeds range {part!r} is empty")
            out += list(range(lo, hi + 1))
        elif part:
            out.append(int(part))
    if not out or any(s < 0 for s in out):
        raise ValueError(f"--seeds must list integers >= 0 (e.g. 1-5 or 1,3,7), got {text!r}")
    return out


def register(sub) -> None:
    from .sumo_compare import DEFAULT_CONTROLLERS, DEFAULT_DT, DEFAULT_T  # noqa: PLC0415

    p = sub.add_parser("sumo", help="one controller in closed loop with the SUMO freeway (ramp meter)")
    p.add_argument("--scenario", default="default", choices=("default",), help="SUMO scenario (network+demand)")
    p.add_argument("--controller", default="backstepping")
    p.add_argument("--duration", type=float, default=DEFAULT_T, help="controlled horizon after warm-up (s)")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help="control period = Edie window (s)")
    p.add_argument("--seed", type=int, default=1)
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
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None)
    p.set_defaults(func=cmd_sumo)

    p = sub.add_parser("sumo-compare", help="controllers on SUMO over several seeds: table with means and spreads")
    p.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS))
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--duration", type=float, default=DEFAULT_T)
    p.add_argument("--dt", type=float, default=DEFAULT_DT)
    p.add_argument("--workers", type=int, default=2, help="parallel SUMO processes")
    p.add_argument("--queue-max", type=int, default=None, help="spill-back limit of the meter (vehicles; default: none)")
    p.add_argument("--calibration", default=None, help="design model: a calibration .json, 'fd' (default) or 'identified'")
    p.add_argument("--no-resume", action="store_true", help="recompute runs already in --out")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="default out/sumo-compare")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sumo-calibrate", help="calibrate the SUMO segment's FD from its own open-loop trajectories")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=1800.0)
    p.add_argument("--out", default=None, help="folder for calibration.json (default: replace the shipped design model)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("sumo-identify", help="identify the design model (lambda1, lambda2, tau) from outflow steps on SUMO")
    p.add_argument("--scenario", default="default", choices=("default",), help="SUMO scenario (network+demand)")
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--dq", type=float, default=0.10, help="step of the commanded outflow (veh/s)")
    p.add_argument("--ship", action="store_true",
                   help="also replace the shipped identified design model (cosim/sumo/identified_calibration.json)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="folder for identify.json and identified_calibration.json "
                                                "(default out/sumo-identify)")
    p.set_defaults(func=cmd_identify)


def cmd_sumo(args) -> int:
    from .controllers import controller_names  # noqa: PLC0415
    from .sumo_compare import run_case, write_report  # noqa: PLC0415

    if args.controller not in controller_names():
        raise ValueError(f"unknown controller {args.controller!r}; allowed: {', '.join(controller_names())}")
    out = Path(args.out or f"out/sumo-{args.controller}")
    case = out / "runs" / f"{args.controller}_seed{args.seed}"
    from .sumo_compare import meter_overrides  # noqa: PLC0415

    plant = {"backend": args.backend}
    if args.gui:
        plant = _gui()
    if args.r_max is not None and not (0.0 < args.r_max <= 3600.0):
        raise ValueError(f"--r-max {args.r_max}: the highest metering rate must be in (0, 3600] veh/h")
    if not (0.0 <= args.amber <= 10.0):
        raise ValueError(f"--amber {args.amber}: must be in [0, 10] s")
    from .sumo.metering import MeterParams  # noqa: PLC0415

    m = MeterParams()
    r_max = m.r_max * 3600.0 if args.r_max is None else args.r_max
    bound = 3600.0 * args.ramp_lanes * args.cars_per_green / (m.min_red + args.amber)
    if r_max > bound + 1e-6:
        raise ValueError(f"--r-max {r_max:g} veh/h: with --amber {args.amber:g} s, --cars-per-green {args.cars_per_green} "
                         f"and --ramp-lanes {args.ramp_lanes} the meter's shortest cycle allows at most {bound:.0f} veh/h")
    plant.update(meter_overrides(args.queue_max, args.cars_per_green, args.ramp_lanes, args.amber, r_max / 3600.0))
    res = run_case(args.controller, args.seed, args.duration, args.dt, str(case), args.calibration, keep_fields=False,
                   plant=plant)
    rep = {"T_s": args.duration, "dt_s": args.dt, "seeds": [args.seed], "controllers": [args.controller],
           "errors": {}, "table": []}
    from .sumo_compare import aggregate  # noqa: PLC0415

    rep["table"] = aggregate([res["summary"]], [args.controller])
    report = write_report(rep, out)
    s = res["summary"]
    s["report"] = str(report)
    if args.json:
        print(json.dumps(s, default=float))
    else:
        print(f"SUMO {args.controller}, seed {args.seed}, {args.duration:g} s: speed std {s['speed_std'] * 3.6:.2f} km/h, "
              f"waves/cell {s['waves_per_cell']:.2f}, TTT incl. ramp queue {s['ttt_net_veh_h']:.1f} veh h, "
              f"throughput {s['throughput_veh_h']:.0f} veh/h, ramp queue max {s['ramp_queue_max']:.0f}, "
              f"RTF {s['rtf']:.0f}; report {report}")
    return 0


def _gui() -> dict:
    """Plant options for sumo-gui in the loop, after checking that a display and sumo-gui exist."""
    import os  # noqa: PLC0415

    from sumo_net.network import find_binary  # noqa: PLC0415

    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ValueError("--gui needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set)")
    find_binary("sumo-gui")  # FileNotFoundError naming the binary if it is missing
    return {"backend": "traci", "gui": True}


def cmd_compare(args) -> int:
    from .sumo_compare import compare, format_table, write_report  # noqa: PLC0415

    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    out = Path(args.out or "out/sumo-compare")
    rep = compare(names, _seeds(args.seeds), out, T=args.duration, dt=args.dt, workers=args.workers,
                  calibration=args.calibration, resume=not args.no_resume, progress=not args.json,
                  queue_max=args.queue_max)
    report = write_report(rep, out)
    rep["report"] = str(report)
    if args.json:
        print(json.dumps(rep, default=float))
    else:
        print(format_table(rep))
        print(f"report: {report}")
    return 0 if not rep["errors"] else 1


def cmd_calibrate(args) -> int:
    from .sumo.calibrate_segment import DEFAULT_CALIBRATION, calibrate_segment  # noqa: PLC0415

    out = Path(args.out) / "calibration.json" if args.out else DEFAULT_CALIBRATION
    res = calibrate_segment(seed=args.seed, T=args.duration, out=out)
    s = {**res.summary(), "written": str(out)}
    print(json.dumps(s, default=float) if args.json else json.dumps(s, indent=1, default=float))
    return 0


def cmd_identify(args) -> int:
    from .sumo.identify import (IDENTIFIED_CALIBRATION, IdentifyParams, identified_values, identify,  # noqa: PLC0415
                                json_safe, write_identified_calibration)
    from .sumo.plant import SumoPlantConfig  # noqa: PLC0415

    seeds = _seeds(args.seeds)
    if not (0.0 < abs(args.dq) <= 0.3):
        raise ValueError(f"--dq {args.dq}: the step must be non-zero and at most 0.3 veh/s (1080 veh/h) in size")
    params = IdentifyParams(seeds=tuple(seeds), dq=args.dq)
    out = Path(args.out or "out/sumo-identify")
    res = identify(SumoPlantConfig(), params, progress=None if args.json else print)
    out.mkdir(parents=True, exist_ok=True)
    (out / "identify.json").write_text(json.dumps(json_safe(res), indent=1) + "\n")
    written = [str(write_identified_calibration(res, out / "identified_calibration.json"))]
    if args.ship:
        written.append(str(write_identified_calibration(res, IDENTIFIED_CALIBRATION)))
    keys = ("lambda1", "lambda1_interval", "lambda2_front", "lambda2_front_interval", "lambda2", "lambda2_interval",
            "tau", "tau_interval", "tau_within_10pct_cost", "fit_rms_residual", "fit_rms_data", "outflow_response")
    s = {**{k: res[k] for k in keys}, "design_values": identified_values(res), "written": written}
    for k in ("lambda1_interval", "lambda2_front_interval", "lambda2_interval", "tau_interval"):
        s[k] = {kk: s[k][kk] for kk in ("mean", "sd", "ci95", "n")}
    print(json.dumps(json_safe(s), default=float) if args.json else json.dumps(json_safe(s), indent=1, default=float))
    return 0
