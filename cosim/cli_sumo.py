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


SCENARIO_HELP = "SUMO scenario: a preset name (sumo-ngsim, sumo-strong-waves) or a scenario .json file"


def register(sub) -> None:
    from .sumo.scenarios import DEFAULT_SCENARIO  # noqa: PLC0415
    from .sumo_compare import DEFAULT_CONTROLLERS, DEFAULT_DT, DEFAULT_T  # noqa: PLC0415

    p = sub.add_parser("sumo", help="one controller in closed loop with the SUMO freeway (ramp meter)")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--controller", default="backstepping")
    p.add_argument("--duration", type=float, default=DEFAULT_T, help="controlled horizon after warm-up (s)")
    p.add_argument("--dt", type=float, default=DEFAULT_DT, help="control period = Edie window (s)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--calibration", default=None, help="design model: a calibration .json (default: shipped)")
    p.add_argument("--backend", default="libsumo", choices=("libsumo", "traci"),
                   help="SUMO client: libsumo in this process (fast) or traci over a socket")
    p.add_argument("--gui", action="store_true", help="run sumo-gui in the loop (traci; needs a display)")
    p.add_argument("--queue-max", type=int, default=None,
                   help="spill-back limit: meter at r_max while the ramp queue reaches this many vehicles (default: none)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None)
    p.set_defaults(func=cmd_sumo)

    p = sub.add_parser("sumo-compare", help="controllers on SUMO over several seeds: table with means and spreads")
    p.add_argument("--controllers", default=",".join(DEFAULT_CONTROLLERS))
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--duration", type=float, default=DEFAULT_T)
    p.add_argument("--dt", type=float, default=DEFAULT_DT)
    p.add_argument("--workers", type=int, default=2, help="parallel SUMO processes")
    p.add_argument("--queue-max", type=int, default=None, help="spill-back limit of the meter (vehicles; default: none)")
    p.add_argument("--calibration", default=None)
    p.add_argument("--no-resume", action="store_true", help="recompute runs already in --out")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="default out/sumo-compare")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sumo-calibrate", help="calibrate the SUMO segment's FD from its own open-loop trajectories")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--duration", type=float, default=1800.0)
    p.add_argument("--out", default=None, help="folder for calibration.json (default: replace the shipped design model)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("sumo-realism", help="stop-and-go statistics of a SUMO scenario's open loop against NGSIM I-80")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help=SCENARIO_HELP)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=1000.0, help="open loop after the warm-up (s, 200-7200; I-80: 1000)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="folder for realism.json")
    p.set_defaults(func=cmd_realism)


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
    plant.update(meter_overrides(args.queue_max))
    res = run_case(args.controller, args.seed, args.duration, args.dt, str(case), args.calibration, keep_fields=False,
                   plant=plant, scenario=args.scenario)
    rep = {"scenario": args.scenario, "T_s": args.duration, "dt_s": args.dt, "seeds": [args.seed], "controllers": [args.controller],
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
                  queue_max=args.queue_max, scenario=args.scenario)
    report = write_report(rep, out)
    rep["report"] = str(report)
    if args.json:
        print(json.dumps(rep, default=float))
    else:
        print(format_table(rep))
        print(f"report: {report}")
    return 0 if not rep["errors"] else 1


def cmd_calibrate(args) -> int:
    from .sumo.calibrate_segment import calibrate_segment  # noqa: PLC0415
    from .sumo.scenarios import load_sumo_scenario, scenario_calibration  # noqa: PLC0415

    config = load_sumo_scenario(args.scenario)
    out = Path(args.out) / "calibration.json" if args.out else scenario_calibration(args.scenario)
    res = calibrate_segment(config, seed=args.seed, T=args.duration, out=out)
    s = {**res.summary(), "written": str(out)}
    print(json.dumps(s, default=float) if args.json else json.dumps(s, indent=1, default=float))
    return 0


def cmd_realism(args) -> int:
    """Realism statistics (cosim.sumo.realism) of I-80 and of the scenario's open loop, and their ratios."""
    import math  # noqa: PLC0415

    from .sumo.realism import STAT_KEYS, i80_stats, ratios, sumo_stats  # noqa: PLC0415
    from .sumo.scenarios import load_sumo_scenario, scenario_name  # noqa: PLC0415

    if args.seed < 0:
        raise ValueError(f"--seed {args.seed}: must be an integer >= 0")
    if not (math.isfinite(args.duration) and 200.0 <= args.duration <= 7200.0 and args.duration % 20.0 == 0):
        raise ValueError(f"--duration {args.duration:g}: must be a multiple of 20 s in [200, 7200] s")
    config = load_sumo_scenario(args.scenario)
    name = scenario_name(args.scenario)
    real = i80_stats()
    model = sumo_stats(config, seed=args.seed, T=args.duration)
    rep = {"scenario": name, "seed": args.seed, "duration_s": args.duration, "ratios": ratios(model, real),
           "i80": real, "sumo": model}
    rep["all_within_20pct"] = all(0.8 <= v <= 1.25 for v in rep["ratios"].values())
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "realism.json").write_text(json.dumps(rep, indent=1, default=float))
    if args.json:
        print(json.dumps(rep, default=float))
        return 0
    print(f"realism: {name} (seed {args.seed}, {args.duration:g} s open loop, 80 m windows at x = "
          + ", ".join(f"{w['window']['x0']:g}-{w['window']['x1']:g}" for w in model["spots"])
          + " m, medians) vs NGSIM I-80 (380-460 m, 1000 s)")
    print(f"{'statistic':24s} {'I-80':>10s} {'SUMO':>10s} {'ratio':>7s}")
    for k in STAT_KEYS:
        r = rep["ratios"][k]
        flag = "" if 0.8 <= r <= 1.25 else "  outside [0.8, 1.25]"
        print(f"{k:24s} {real[k]:10.3f} {model[k]:10.3f} {r:7.2f}{flag}")
    print(f"segment end (last 100 m) mean speed {model['end_speed_kmh']:.1f} km/h, outflow {model['outflow_veh_h']:.0f} veh/h")
    return 0
