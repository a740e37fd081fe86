"""The `cosim` command line. Thin: parse, call the library, print, write files."""

from __future__ import annotations

import argparse
import math
import sys
import time
import zipfile
from pathlib import Path

import numpy as np

from cosim import metrics, plots
from cosim.bench import run_bench
from cosim.cli import guard
from cosim.cli.checks import check_out_dir
from cosim.controllers import REGISTRY, controller_names, controllers_in, make_controller, unknown_controller
from cosim.scenarios import IC_NAMES, PLANTS, InitialCondition, get_scenario, scenario_names
from cosim.simulate import simulate
from cosim.study.sumo_compare import (DEFAULT_DT, compare, default_horizon, design_scenario, format_paired_table,
                                      format_table, write_report)
from cosim.plots.sumo import paired_forest
from cosim.study.paired import SUMMARY_METRICS, summary_table
from cosim.sumo.backend import SumoStartError
from cosim.sumo.scenarios import DEFAULT_SCENARIO, read_scenario
from cosim.sumo.scenarios import scenario_names as sumo_scenario_names
from models.arz import PlantBlowUp
from models.jsonio import dumps, write_json
from models.kernels import closed_form, kernel_errors, numerical_kernels
from models.two_sided import convergence_times


def _print(obj: dict, as_json: bool, table=None) -> None:
    if as_json:
        print(dumps(obj))
    elif table is not None:
        print(table)
    else:
        print(dumps(obj, indent=2))


def _scenario_args(p: argparse.ArgumentParser, T_default: float | None = None) -> None:
    p.add_argument("--scenario", default="paper-nominal",
                   help=f"preset ({', '.join(scenario_names())}) or a calibration result .json")
    p.add_argument("--ic", default=None, choices=IC_NAMES, help="initial condition (default stop-and-go)")
    p.add_argument("--ic-file", default=None,
                   help="user-supplied initial fields: .npz with arrays x (m), rho (veh/m), v (m/s)")
    p.add_argument("--plant", default="nonlinear", choices=PLANTS,
                   help="nonlinear ARZ finite volumes or the linearized Riemann system (default nonlinear)")
    p.add_argument("--T", type=float, default=T_default, help="horizon (s); default 300 s or 2 t_F if longer")
    p.add_argument("--nx", type=int, default=None, help="cells (default 100)")
    p.add_argument("--dt", type=float, default=None, help="control period (s); default 0.9 of the CFL limit")
    p.add_argument("--q-max", type=float, default=None, help="actuator limit: max outflow (veh/h)")
    p.add_argument("--q-min", type=float, default=None, help="actuator limit: min outflow (veh/h)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="directory for results and plots")


def _check_scenario_options(args) -> None:
    """Refuse impossible numeric options naming the option, its value and the allowed range."""
    T = getattr(args, "T", None)
    if T is not None and not (math.isfinite(T) and T > 0):
        raise ValueError(f"--T {T:g}: the horizon must be a positive number of seconds")
    dt = getattr(args, "dt", None)
    if dt is not None and not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"--dt {dt:g}: the control period must be a positive number of seconds")
    nx = getattr(args, "nx", None)
    if nx is not None and not 8 <= nx <= 20000:
        raise ValueError(f"--nx {nx}: cells must be between 8 and 20000")
    for name in ("q_min", "q_max"):
        q = getattr(args, name, None)
        if q is not None and not (q >= 0 and not math.isnan(q)):
            raise ValueError(f"--{name.replace('_', '-')} {q:g} veh/h: an outflow limit must be >= 0 veh/h")
    q_min, q_max = getattr(args, "q_min", None), getattr(args, "q_max", None)
    if q_min is not None and q_max is not None and not q_min < q_max:
        raise ValueError(f"--q-min {q_min:g} veh/h must be below --q-max {q_max:g} veh/h")
    N = getattr(args, "N", None)
    if N is not None:
        check_solver_nodes(N, "--N")
    for name in ("kp", "ki"):
        g = getattr(args, name, None)
        if g is not None and not math.isfinite(g):
            raise ValueError(f"--{name} {g:g}: a PI gain must be a finite number")


SOLVER_NODES = (4, 2000)  # grid intervals of the numerical kernel solver (N = 2000: about 0.1 GiB of kernels)


def check_solver_nodes(N: int, option: str) -> None:
    lo, hi = SOLVER_NODES
    if not lo <= N <= hi:
        raise ValueError(f"{option} {N}: the kernel solver's grid intervals must be between {lo} and {hi}")


def warn_unreachable_equilibrium(sc) -> str | None:
    """A warning (printed before the run) when q* lies outside the actuator limits [q_min, q_max]."""
    q = sc.eq.q_star
    if sc.q_min <= q <= sc.q_max:
        return None
    hi = "inf" if math.isinf(sc.q_max) else f"{sc.q_max * 3600:.0f}"
    return (f"warning: the equilibrium outflow q* = {q * 3600:.0f} veh/h lies outside the actuator limits "
            f"[{sc.q_min * 3600:.0f}, {hi}] veh/h: the equilibrium cannot be reached and the command will "
            "be pinned at a limit")


def _scenario(args):
    _check_scenario_options(args)
    sc = get_scenario(args.scenario, ic=args.ic, plant=args.plant, nx=args.nx, dt=args.dt,
                      q_min=None if args.q_min is None else args.q_min / 3600.0,
                      q_max=None if args.q_max is None else args.q_max / 3600.0)
    T = args.T if args.T is not None else max(300.0, 2.0 * sc.model.t_F)
    if args.dt is not None and args.dt > T:
        horizon = f"--T {T:g} s" if args.T is not None else f"{T:g} s (the default horizon)"
        raise ValueError(f"--dt {args.dt:g} s: the control period must not exceed the horizon {horizon}")
    sc = sc.with_(T=T)
    if getattr(args, "ic_file", None):
        sc = sc.with_(ic=load_ic_file(args.ic_file, sc.L))
    return sc


def _warn_before_run(sc) -> None:
    """The warnings printed before a run, once every input has been accepted (a refused input is one line)."""
    for msg in (warn_unreachable_equilibrium(sc), warn_ic_span(sc)):
        if msg:
            print(msg, file=sys.stderr)


def warn_ic_span(sc) -> str | None:
    """A warning when the x of an --ic-file spans less than a hundredth of the road (x in km, not m)."""
    x = getattr(sc.ic, "x", None)
    if sc.ic.kind != "field" or not x:
        return None
    span = x[-1] - x[0]
    if span >= sc.L / 100.0:
        return None
    hint = " (x in km instead of m?)" if abs(span * 1000.0 / sc.L - 1.0) < 0.5 else ""
    return (f"warning: --ic-file x spans {span:g} m of the {sc.L:g} m road{hint}; "
            "the run goes on")


def load_ic_file(path: str, L: float):
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"--ic-file {path}: is a directory, not an .npz file")
    if not p.is_file():
        raise FileNotFoundError(f"--ic-file {path}: no such file")
    with open(p, "rb") as fh:
        if fh.read(4) != b"PK\x03\x04":
            raise ValueError(f"--ic-file {path}: not an .npz file (numpy.savez writes one with arrays x, rho, v)")
    try:
        with np.load(p) as a:
            missing = [k for k in ("x", "rho", "v") if k not in a.files]
            if missing:
                raise ValueError(f"{path}: missing array(s) {', '.join(missing)}; need x (m), rho (veh/m), v (m/s)")
            x, rho, v = (np.asarray(a[k], dtype=float) for k in ("x", "rho", "v"))
    except (OSError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"--ic-file {path}: not a readable .npz file, truncated or corrupt ({e})") from None
    if not (x.shape == rho.shape == v.shape and x.ndim == 1 and x.size >= 2):
        raise ValueError(f"{path}: x, rho, v must be 1-D arrays of one length >= 2, got {x.shape}, {rho.shape}, {v.shape}")
    for nm, arr in (("x", x), ("rho", rho), ("v", v)):
        if not np.isfinite(arr).all():
            raise ValueError(f"{path}: array {nm} has non-finite values (first at index {int(np.argmin(np.isfinite(arr)))})")
    if (rho <= 0).any() or (v <= 0).any():
        raise ValueError(f"{path}: rho and v must be positive")
    if np.any(np.diff(x) <= 0) or x[0] < 0 or x[-1] > L:
        raise ValueError(f"{path}: x must increase strictly within [0, {L:g}] m")
    return InitialCondition("field", x=tuple(x), rho=tuple(rho), v=tuple(v))


def cmd_pde(args) -> int:
    sc = _scenario(args)
    ctrl = make_controller(args.controller, sc, N=args.N, kp=args.kp, ki=args.ki, **_operator_options(args))
    w = args.sensing_window
    if w is not None and not (math.isfinite(w) and w > 0):
        raise ValueError(f"--sensing-window {w:g}: must be a positive time (s)")
    _warn_before_run(sc)
    stem = Path(args.out) / f"{sc.name}_{sc.plant}_{args.controller}" if args.out else None
    try:
        r = simulate(sc, ctrl, sensing_window=w)
    except PlantBlowUp as e:
        raise _blow_up_refusal(args, ctrl, e) from None
    except KeyboardInterrupt as e:
        raise _pde_interrupted(e, sc, stem) from None

    out = {"scenario": sc.name, "plant": sc.plant, "ic": sc.ic.kind, "T_s": sc.T, "nx": sc.nx,
           **metrics.summary(r, sc.model.t_F), "lambda1": sc.model.lambda1, "lambda2": sc.model.lambda2,
           "t_two_sided_s": convergence_times(sc.model)["two_sided_s"],
           "actuators": list(getattr(ctrl, "actuators", ("outlet",)))}
    if getattr(ctrl, "kp", None) is not None:
        out["pi_gains"] = {"kp": ctrl.kp, "ki": ctrl.ki}
    if stem is not None:
        r.save(stem)
        files = [plots.heatmaps(r, stem.with_name(stem.name + "_fields.png")),
                 plots.surfaces(r, stem.with_name(stem.name + "_surface.png")),
                 plots.comparison([r], stem.with_name(stem.name + "_outflow_norm.png"))]
        out["files"] = [str(f) for f in files] + [str(stem) + ".npz", str(stem) + ".json"]
    ct = out["convergence_time_s"]
    table = "\n".join([
        f"scenario {sc.name} ({sc.plant} plant, ic {sc.ic.kind}, nx {sc.nx}, T {sc.T:g} s), controller {r.controller}",
        f"  t_F = {sc.model.t_F:.2f} s (one-sided), {out['t_two_sided_s']:.2f} s (two-sided)   actuators "
        f"{'+'.join(out['actuators'])}   convergence time (norm < 1e-2 for good) = "
        + ("never" if ct is None else f"{ct:.2f} s"),
        "  relative norm: " + "  ".join(f"t={k}s: {v:.3e}" for k, v in out["rel_norm_at"].items()),
        f"  wall {out['wall_s']:.3f} s for {out['steps']} steps (dt {out['dt_s']:.4f} s), "
        f"controller {out['per_step_controller_s'] * 1e6:.2f} us/step",
    ] + [f"  wrote {f}" for f in out.get("files", [])])
    _print(out, args.json, table)
    return 0


def _blow_up_refusal(args, ctrl, e: PlantBlowUp) -> Exception:
    """The plant left the admissible set: name the options that drove it there where the user gave them
    (PI gains, an outflow cap), else the plant's own words."""
    what = " ".join(str(e).split())
    if getattr(ctrl, "kp", None) is not None and (args.kp is not None or args.ki is not None):
        return PlantBlowUp(f"--kp {ctrl.kp:g} --ki {ctrl.ki:g}: the PI gains drive the state out of the admissible "
                           f"set ({what}); try gains nearer the tuning rule (leave --kp/--ki out)")
    if args.q_max is not None or args.q_min is not None:
        lim = " ".join(f"--{n.replace('_', '-')} {getattr(args, n):g} veh/h" for n in ("q_min", "q_max")
                       if getattr(args, n) is not None)
        return PlantBlowUp(f"{lim}: the actuator limits drive the state out of the admissible set ({what})")
    return e


def _pde_interrupted(e: KeyboardInterrupt, sc, stem: Path | None) -> KeyboardInterrupt:
    """Ctrl-C / SIGTERM in a PDE run: with --out, the completed control periods are written
    (``complete: false``) and named; without it nothing was kept."""
    part = getattr(e, "partial", None)
    done = f"interrupted at t = {float(part.t[-1]):g} s of {sc.T:g} s" if part is not None and len(part.t) else "interrupted"
    if stem is None or part is None:
        return type(e)(f"{done}; nothing was kept (no --out); run the command again to start over")
    npz, js = part.save(stem)
    return type(e)(f"{done}; kept the completed periods in {npz} and {js} (complete: false); "
                   "run the command again to start over")


def _operator_options(args) -> dict:
    """--operator-fallback / --operator-tol of the kernel operators (only these take them)."""
    names = getattr(args, "controller", None) or ""
    is_operator = names in REGISTRY and REGISTRY[names].kind == "operator"
    w = getattr(args, "weights", None)
    if w is not None:
        if not is_operator:
            operators = [n for n, e in REGISTRY.items() if e.kind == "operator"]
            raise ValueError(f"--weights {w}: only operator controllers ({', '.join(operators)}) "
                             f"take weights, not --controller {names}")
        if Path(w).is_dir():
            raise ValueError(f"--weights {w}: is a directory, not a checkpoint file")
        if not Path(w).is_file():
            raise FileNotFoundError(f"--weights {w}: no such file (a checkpoint written by `cosim train {names}`)")
    if not is_operator:
        return {}
    tol = args.operator_tol
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f"--operator-tol must be a positive number (max kernel error / max|K|), got {tol!r}")
    opts = {"fallback": args.operator_fallback}
    w = getattr(args, "weights", None)
    if w is not None:
        opts["operator"] = w
    if names.endswith("-kernels"):
        opts["tol"] = tol
    return opts


def compare_runs(sc, names: list[str], N: int = 100, skip_inapplicable: bool = False) -> tuple[list, dict]:
    """Closed loops of the named controllers against exact backstepping on scenario sc. With
    skip_inapplicable, a controller that does not apply to the scenario (an operator outside its
    training box, the PINN away from its one point) is skipped and listed with the reason."""
    ref = simulate(sc, make_controller("backstepping", sc))
    if sc.dt is None:  # every run on the reference's grid (inlet controllers would default to a shorter period)
        sc = sc.with_(dt=ref.timings["dt"])
    rows, results, skipped = [], [ref], []
    for name in names:
        if name == "backstepping":
            r = ref
        else:
            try:
                ctrl = make_controller(name, sc, N=N)
            except ValueError as e:
                if not skip_inapplicable:
                    raise
                skipped.append({"controller": name, "reason": str(e)})
                continue
            r = simulate(sc, ctrl)
        if r is not ref:
            results.append(r)
        row = {"controller": name, **metrics.errors_vs(r, ref), **metrics.indices_percent(r, ref),
               "per_step_us": r.timings["per_step_controller_s"] * 1e6,
               "convergence_time_s": metrics.convergence_time(r), "rel_norm_final": float(r.rel_norm[-1])}
        rows.append(row)
    return results, {"scenario": sc.name, "plant": sc.plant, "T_s": sc.T, "nx": sc.nx, "t_F_s": sc.model.t_F,
                     "reference": "backstepping", "rows": rows, "skipped": skipped}


def _compare_table(rep: dict) -> str:
    head = (f"{'controller':24s} {'MSE_rho %':>10s} {'MSE_v %':>10s} {'max|drho|':>10s} {'mean|drho|':>10s} "
            f"{'max|dv|':>9s} {'mean|dv|':>9s} {'fuel %':>8s} {'comfort %':>9s} {'TTT %':>8s} {'us/step':>8s} {'t_conv s':>8s}")
    lines = [f"{rep['scenario']} ({rep['plant']} plant, T {rep['T_s']:g} s, nx {rep['nx']}, t_F {rep['t_F_s']:.1f} s); "
             "errors against exact backstepping; rho in veh/km, v in km/h", head]
    for r in rep["rows"]:
        ct = r["convergence_time_s"]
        lines.append(
            f"{r['controller']:24s} {100 * r['mse_rho']:10.3e} {100 * r['mse_v']:10.3e} {r['max_abs_rho_veh_km']:10.3g} "
            f"{r['mean_abs_rho_veh_km']:10.3g} {r['max_abs_v_km_h']:9.3g} {r['mean_abs_v_km_h']:9.3g} "
            f"{r['fuel_pct']:8.2f} {r['comfort_pct']:9.2f} {r['ttt_pct']:8.2f} {r['per_step_us']:8.2f} "
            f"{'never' if ct is None else f'{ct:.1f}':>8s}")
    for sk in rep.get("skipped", []):
        lines.append(f"skipped {sk['controller']}: does not apply to this scenario ({sk['reason']})")
    return "\n".join(lines)


def cmd_compare(args) -> int:
    sc = _scenario(args)
    names = args.controllers.split(",") if args.controllers else controllers_in("compare")
    if len(set(names)) != len(names):
        raise ValueError(f"--controllers {args.controllers}: lists a controller twice")

    for n in names:
        if n not in controller_names():
            raise unknown_controller(n, "--controllers")
    _warn_before_run(sc)
    results, rep = compare_runs(sc, names, N=args.N, skip_inapplicable=not args.controllers)
    table = _compare_table(rep)
    if args.out:
        d = Path(args.out)
        d.mkdir(parents=True, exist_ok=True)
        files = [plots.comparison(results, d / f"{sc.name}_{sc.plant}_compare_norm_outflow.png"),
                 plots.comparison_fields(results, d / f"{sc.name}_{sc.plant}_compare_fields.png")]
        write_json(d / f"{sc.name}_{sc.plant}_compare.json", rep, indent=2)
        (d / f"{sc.name}_{sc.plant}_compare.md").write_text(
            f"# Controller comparison: {sc.name}, {sc.plant} plant\n\n```\n{table}\n```\n\n"
            + "".join(f"![{f.name}]({f.name})\n\n" for f in files)
            + "Fuel and TTT move together: the constant b0 term dominates the fuel model (docs/theory.md, section 6).\n")
        rep["files"] = [str(f) for f in files] + [str(d / f"{sc.name}_{sc.plant}_compare.{ext}") for ext in ("json", "md")]
        table += "".join(f"\nwrote {f}" for f in rep["files"])
    _print(rep, args.json, table)
    return 0


def cmd_kernels(args) -> int:
    check_solver_nodes(args.n, "--n")
    sc = get_scenario(args.scenario)
    exact = closed_form(sc.model, args.n)
    if args.method == "closed-form":
        t0 = time.perf_counter()
        k = closed_form(sc.model, args.n)
        solve_s = time.perf_counter() - t0
    elif args.method == "numerical":
        numerical_kernels(sc.model, args.n)  # warm caches
        t0 = time.perf_counter()
        k = numerical_kernels(sc.model, args.n)
        solve_s = time.perf_counter() - t0
    else:
        raise ValueError(f"unknown kernel method {args.method!r}; allowed: closed-form, numerical")
    out = {"scenario": sc.name, "method": args.method, "N": args.n, **kernel_errors(k, exact), "solve_s": solve_s,
           "lambda1": sc.model.lambda1, "lambda2": sc.model.lambda2, "tau": sc.tau, "L": sc.L}
    if args.out:
        d = Path(args.out)
        d.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(d / f"kernels_{sc.name}_{args.method}_N{args.n}.npz", Kw=k.Kw, Kv=k.Kv, grid=k.grid)
        plots.kernels_plot(k.Kw, k.Kv, sc.L, d / f"kernels_{sc.name}_{args.method}_N{args.n}.png",
                           f"{sc.name}: {args.method} kernels, N = {args.n}")
        out["files"] = [str(d / f"kernels_{sc.name}_{args.method}_N{args.n}.{ext}") for ext in ("npz", "png")]
    table = (f"{sc.name}: {args.method} kernels at N = {args.n}: max abs err {out['max_abs_err']:.3e} 1/m, "
             f"max rel err {out['max_rel_err']:.3e} (of max|K| = {out['max_abs_K']:.4e}), solve {solve_s * 1e3:.3f} ms")
    table += "".join(f"\n  wrote {f}" for f in out.get("files", []))
    if args.method == "closed-form":
        out["note"] = "the closed form is the oracle the other kernels are measured against: its error is 0 by definition"
        table += "\n  (" + out["note"] + ")"
    _print(out, args.json, table)
    return 0


def cmd_bench(args) -> int:
    rep = run_bench(quick=args.quick)
    if args.out:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        write_json(Path(args.out) / "bench.json", rep, indent=2)
    _print(rep, args.json)
    return 0


MAIN_SEEDS_NOTE = ("The main job runs {n} seeds (`cosim main --seeds N`) to stay near 10 minutes on 2 cores (run times: "
                   "docs/sumo.md, \"Paired protocol\"); the intervals narrow with more seeds: "
                   "`cosim sumo-compare --seeds 1-20`.")


def cmd_main(args) -> int:
    """The main job on embedded defaults: every controller on the SUMO freeway (paired over 5 seeds,
    3 t_F of control after the warm-up) and on the paper nominal case of both PDE plants; one report."""
    if args.seeds < 2:
        raise ValueError(f"--seeds {args.seeds}: need at least 2 seeds for the paired intervals")
    from cosim.cli.sumo import check_count, check_duration  # lazy: cosim.cli imports its sub-command modules only in build_parser  # noqa: PLC0415

    if args.seeds > 1000:
        raise ValueError(f"--seeds {args.seeds}: at most 1000 seeds (runs 1..N per controller)")
    check_duration(args.duration, dt=DEFAULT_DT)
    check_count(args.workers, "--workers", "the number of parallel SUMO processes")
    args.workers = guard.cap_workers(args.workers, "main")
    out = Path(args.out or "out/main")
    out.mkdir(parents=True, exist_ok=True)
    sumo_names = controllers_in("sumo-compare", "sumo")
    seeds = list(range(1, args.seeds + 1))
    T = args.duration if args.duration is not None else default_horizon(design_scenario())
    print(f"SUMO freeway: {', '.join(sumo_names)} x seeds {seeds[0]}-{seeds[-1]} (paired), {T:g} s of control "
          "each (runs already in the output folder are reused) ...", flush=True)
    rep = compare(sumo_names, seeds, out / "sumo", T=args.duration, workers=args.workers, skip_inapplicable=True)
    if rep.get("interrupted"):
        return 130
    sumo_report = write_report(rep, out / "sumo")
    summary = _main_summary(rep, out)
    sumo_table = (format_paired_table(rep) + "\n\n" + MAIN_SEEDS_NOTE.format(n=len(seeds)) + "\n\n"
                  "Means ± standard deviations over the seeds:\n\n" + format_table(rep))
    print(sumo_table + "\n")
    pde_names = controllers_in("compare")
    sections = [("SUMO freeway with ramp meter", f"{sumo_table}\n\nDetails and plots: [sumo/report.md](sumo/report.md)")]
    report = {"sumo": rep}
    for plant in ("nonlinear", "linear"):
        sc = get_scenario("paper-nominal", plant=plant)
        results, prep = compare_runs(sc, pde_names)
        plots.comparison(results, out / f"paper-nominal_{plant}_norm_outflow.png")
        plots.comparison_fields(results, out / f"paper-nominal_{plant}_fields.png")
        table = _compare_table(prep)
        print(table + "\n")
        report[plant] = prep
        sections.append((f"PDE, paper nominal, {plant} plant",
                         f"```\n{table}\n```\n\n![](paper-nominal_{plant}_norm_outflow.png)\n"
                         f"![](paper-nominal_{plant}_fields.png)"))
    write_json(out / "main.json", report, indent=2)
    (out / "report.md").write_text("# Main job\n\n" + summary + "\n\n"
                                   + "\n\n".join(f"## {h}\n\n{b}" for h, b in sections) + "\n")
    print(f"report: {out / 'report.md'} (SUMO: {sumo_report})")
    return 0 if not rep["errors"] else 1


def _main_summary(rep: dict, out: Path) -> str:
    """The report's first screen: the paired differences against the fixed-rate meter as a figure (means
    and 95 % intervals) and a table of at most six columns; the full tables follow in the report."""
    if not rep.get("paired"):
        return rep.get("paired_note") or "No paired differences (too few finished runs)."
    png = paired_forest(rep["paired"], SUMMARY_METRICS, out / "summary.png",
                                   title=f"{rep['scenario']}: {len(rep['paired_seeds'])} paired seeds")
    return (f"SUMO freeway ({rep['scenario']}), every controller against the fixed-rate meter on the same "
            f"{len(rep['paired_seeds'])} seeds: mean paired difference in % (lower is better), 95 % intervals in "
            f"the figure (grey: the interval holds 0).\n\n![]({png.name})\n\n{summary_table(rep['paired'])}")


def cmd_list(args) -> int:
    """What the names on the command line can be: controllers (with their actuators and kind), PDE
    scenario presets, SUMO scenario presets and the plants."""
    ctrls = [{"name": n, "kind": REGISTRY[n].kind, "actuators": list(REGISTRY[n].actuators),
              "plants": list(REGISTRY[n].plants), "groups": sorted(REGISTRY[n].groups),
              "weights": REGISTRY[n].weights, "scenarios": REGISTRY[n].scenarios, "description": REGISTRY[n].description}
             for n in controller_names()]
    pde = [{"name": n, "lambda1": get_scenario(n).model.lambda1, "lambda2": get_scenario(n).model.lambda2,
            "tau": get_scenario(n).tau, "L": get_scenario(n).L, "t_F": get_scenario(n).model.t_F}
           for n in scenario_names()]
    sumo = [{"name": n, "default": n == DEFAULT_SCENARIO, "description": read_scenario(n).get("description", "")}
            for n in sumo_scenario_names()]
    out = {"controllers": ctrls, "pde_scenarios": pde, "sumo_scenarios": sumo,
           "plants": ["nonlinear", "linear", "sumo"]}
    lines = ["controllers (kind, actuators, plants):"]
    wa = max(len("+".join(c["actuators"])) for c in ctrls)
    lines += [f"  {c['name']:34s} {c['kind']:11s} {'+'.join(c['actuators']):{wa}s} {', '.join(c['plants'])}"
              for c in ctrls]
    lines += ["PDE scenarios (lambda1, lambda2 m/s, tau s, L m, t_F s):"]
    lines += [f"  {p['name']:20s} {p['lambda1']:7.3f} {p['lambda2']:7.3f} {p['tau']:6g} {p['L']:6g} {p['t_F']:7.1f}"
              for p in pde]
    lines += ["SUMO scenarios:"] + [f"  {x['name']:20s}{' (default)' if x['default'] else ''}" for x in sumo]
    lines += ["plants: nonlinear, linear (PDE: cosim pde --plant), sumo (cosim sumo, sumo-compare)"]
    _print(out, args.json, "\n".join(lines))
    return 0


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error in ONE line (exit code 2) instead of the usage block:
    `cosim pde: error: argument --nx: invalid int value: 'abc' (see cosim pde --help)`."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog="cosim", description="ARZ boundary control: PDE closed loops, kernels, "
                                 "operators, calibration, SUMO co-simulation")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("pde", help="one closed loop on a PDE plant")
    _scenario_args(p)
    p.add_argument("--controller", default="backstepping", help=f"one of {', '.join(controller_names())}")
    p.add_argument("--N", type=int, default=100, help="nodes of the numerical kernel solver")
    p.add_argument("--kp", type=float, default=None, help="PI proportional gain (default: tuning rule)")
    p.add_argument("--ki", type=float, default=None, help="PI integral gain 1/s (default: tuning rule)")
    p.add_argument("--sensing-window", type=float, default=None,
                   help="the controller sees Edie averages over this last window (s; default: the state itself)")
    p.add_argument("--operator-fallback", choices=("none", "exact"), default="none",
                   help="operator controllers: 'exact' = exact backstepping outside the training box or where "
                        "the operator's measured kernel error exceeds --operator-tol (default none: refuse / warn)")
    p.add_argument("--weights", default=None,
                   help="operator controllers: a checkpoint file (from `cosim train`) instead of the shipped weights")
    p.add_argument("--operator-tol", type=float, default=1e-3,
                   help="kernel operators: accepted measured error (max abs error / max|K|) at the design point "
                        "(default 1e-3)")
    p.set_defaults(func=cmd_pde)

    p = sub.add_parser("compare", help="controllers against exact backstepping (paper-style table)")
    _scenario_args(p)
    p.add_argument("--controllers", default=None, help="comma-separated names (default: every controller but ALINEA)")
    p.add_argument("--N", type=int, default=100, help="nodes of the numerical kernel solver (default 100)")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("kernels", help="backstepping kernels and their error against the closed form")
    p.add_argument("--scenario", default="paper-nominal",
                   help="preset or calibration .json whose design model the kernels are for (default paper-nominal)")
    p.add_argument("--method", default="numerical", choices=("closed-form", "numerical"),
                   help="numerical solver (measured against the closed form) or the closed form itself (default numerical)")
    p.add_argument("--n", type=int, default=100, help="grid intervals N of the (N+1) x (N+1) triangle (default 100)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default=None, help="directory for the kernels (.npz) and their plot")
    p.set_defaults(func=cmd_kernels)

    p = sub.add_parser("bench", help="performance benchmarks (machine-readable with --json)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--json", action="store_true", help="print the benchmark report as one JSON object")
    p.add_argument("--out", default=None, help="directory for bench.json")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("list", help="controllers, PDE scenarios, SUMO scenarios and plants (what the names mean)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser("main", help="the main job on embedded defaults (SUMO comparison + PDE comparison)")
    p.add_argument("--out", default=None, help="output directory (default out/main)")
    p.add_argument("--seeds", type=int, default=4, help="SUMO seeds 1..N (paired: the same for every controller; default 4, about 10 minutes on 2 cores)")
    p.add_argument("--duration", type=float, default=None,
                   help="SUMO controlled horizon (s); default 3 t_F of the segment's design model")
    p.add_argument("--workers", type=int, default=2, help="parallel SUMO processes")
    p.set_defaults(func=cmd_main)

    from cosim.cli import calibrate as cli_calibrate, drivers as cli_drivers, study as cli_study, sumo as cli_sumo, train as cli_train  # lazy: the sub-command modules load with the parser, not on `import cosim.cli` (python -m cosim.cli.train runs one as __main__)  # noqa: PLC0415

    for m in (cli_calibrate, cli_train, cli_sumo, cli_drivers, cli_study):
        m.register(sub)
    return ap


DEFAULT_OUT = {"sumo": lambda a: f"out/sumo-{a.controller}", "sumo-compare": lambda a: "out/sumo-compare",
               "sumo-frontier": lambda a: "out/sumo-frontier", "sumo-calibrate": lambda a: "out/sumo-calibrate",
               "sumo-identify": lambda a: "out/sumo-identify", "main": lambda a: "out/main"}


def _out_of(args) -> str | None:
    """The command's output folder (--out or its default), None for train (its --out is a file)."""
    if args.command == "train":
        return None
    out = getattr(args, "out", None)
    if out is None and args.command in DEFAULT_OUT:
        out = DEFAULT_OUT[args.command](args)
    return out


def _run(args, out: guard.OutFiles) -> tuple[int, str | None]:
    """(exit code, the one line for stderr or None): every failure of the command in one line."""
    try:
        if getattr(args, "out", None) and args.command != "train":  # train --out is a checkpoint file
            check_out_dir(args.out)
        return args.func(args), None
    except SumoStartError as e:
        line, code = guard.sumo_refusal_line(args.command, args, e)
        if code == 2:
            out.remove_written()  # the input files of a run that never started
        return code, line
    except (ValueError, FileNotFoundError, FloatingPointError) as e:  # StudyError is a ValueError
        return 2, f"cosim {args.command}: error: {e}"
    except OSError as e:  # the machine, not the input (a full disk): the message names the file
        return 1, guard.machine_failure_line(args.command, e, out)
    except KeyboardInterrupt as e:  # commands that keep partial results say so in the exception
        return 130, "\n" + guard.interrupted_line(args.command, str(e), out)


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    out = guard.OutFiles(_out_of(args))
    with guard.sigterm_as_ctrl_c(), guard.held_warnings() as caught:
        code, line = _run(args, out)
    if code == 0:  # after a failure its one line is all
        for w in guard.warning_lines(caught, args.command):
            print(w, file=sys.stderr)
    if line:
        print(line, file=sys.stderr)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
