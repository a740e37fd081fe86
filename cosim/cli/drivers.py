"""`cosim sumo-drivers`: calibrate SUMO's car-following models on the leader-follower pairs of a
trajectory table (the shipped NGSIM I-80 extract by default).

    cosim sumo-drivers [DATA] [--model idm|w99|all] [--min-duration 20] [--step 0.5] [--action-steps 0.5,1]
                       [--json] [--out DIR]

Prints, per model, the pairs found and kept, the fit error (median spacing RMSE in m and in % of the
mean spacing), the error of one parameter set on the half of the pairs it was not fitted on, and the
parameter population (medians, quartiles, identifiability). OUT (default out/sumo-drivers) holds
drivers.json and one fits-MODEL.jsonl per model; a rerun with the same OUT resumes.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

from models.jsonio import dumps, write_json


__all__ = ["register"]

SHIPPED = Path(__file__).resolve().parents[2] / "data" / "ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"
MODEL_CHOICES = ("idm", "w99", "all")


def register(sub) -> None:
    p = sub.add_parser("sumo-drivers", help="calibrate SUMO's IDM and W99 drivers on the leader-follower pairs of "
                                            "trajectory data (default: the shipped NGSIM I-80 extract)")
    p.add_argument("data", nargs="?", default=None, help="NGSIM trajectory table (default: the shipped I-80 extract)")
    p.add_argument("--model", default="all", choices=MODEL_CHOICES, help="car-following model (default all)")
    p.add_argument("--min-duration", type=float, default=20.0,
                   help="shortest pair kept (s, 5-300; default 20)")
    p.add_argument("--step", type=float, default=0.5,
                   help="SUMO step length the models run at (s, a multiple of the 0.1 s frames in [0.1, 1]; "
                        "default 0.5, the plant's)")
    p.add_argument("--action-steps", default=None,
                   help="candidate SUMO action steps, the drivers' reaction interval (s, comma-separated multiples "
                        "of --step up to 3 s, e.g. 0.5,1,1.5,2; each is fitted on every pair and the smallest median "
                        "spacing RMSE is kept; default: --step, SUMO's default of acting every step)")
    p.add_argument("--objective", default="spacing", choices=("spacing", "mixed"),
                   help="measure of fit minimised per pair: the spacing RMSE (spacing, default) or the spacing and "
                        "speed errors together, each relative to the recorded series (mixed)")
    p.add_argument("--lanes", default="1-6", help="lanes whose pairs are used (default 1-6, the mainline)")
    p.add_argument("--seed", type=int, default=0, help="seed of the optimiser and of the hold-out split")
    p.add_argument("--population-fit", default="independent", choices=("independent", "hierarchical"),
                   help="the driver population: the log-normal of the drivers' own fits (independent, default) or "
                        "estimated hierarchically, each driver's fit weighed by what its pair can tell under a "
                        "population prior estimated with them (hierarchical: short pairs' unidentified fits drawn "
                        "to the population instead of widening it)")
    g = p.add_argument_group("a SUMO scenario with these drivers")
    g.add_argument("--scenario-out", default=None, metavar="FILE.json",
                   help="also write a scenario file: --base with its cars drawn from the fitted population "
                        "(then `cosim sumo-calibrate --scenario FILE.json` makes its design calibration)")
    g.add_argument("--base", default=None, help="scenario whose network, demand and meter the new one keeps "
                                                "(default: the default scenario)")
    g.add_argument("--scenario-model", default="idm", choices=("idm", "w99"),
                   help="which fitted model the scenario's drivers use (default idm)")
    g.add_argument("--scenario-noise", default="none", metavar="none|fitted|SIGMA,CORRELATION",
                   help="the scenario's IDM drivers: fixed headways (none, default), the headway noise fitted on "
                        "the pairs (fitted), or a given one (std of log tau, correlation time in s; "
                        "SumoPlantConfig.driver_noise)")
    g.add_argument("--scenario-median", default=None, metavar="PARAM=VALUE[,PARAM=VALUE]",
                   help="set the drawn population's median of a parameter (e.g. tau=1.07; its log-normal moved, "
                        "spread and correlations kept) within the 95 %% interval the fitted drivers give for it; "
                        "default: the fitted medians")
    g.add_argument("--types", type=int, default=100, help="driver types drawn (2-1000; default 100)")
    g.add_argument("--draw-seed", type=int, default=1, help="seed of the draw of the driver types (default 1)")
    g.add_argument("--scenario-draw", default="once", choices=("once", "per-run"),
                   help="the scenario's driver types: one draw for every run (once, default: --draw-seed) or a draw "
                        "of their own for every run (per-run: draw seed 1000 + the run's seed, so that a median over "
                        "seeds is one over draws of the drivers; SumoPlantConfig.driver_draw)")
    g.add_argument("--scenario-population", default="lognormal", choices=("lognormal", "empirical"),
                   help="what the driver types are drawn from: the log-normal fit of the fitted drivers' parameters "
                        "(lognormal, default) or the fitted drivers themselves, drawn with replacement (empirical: "
                        "every dependence between a driver's parameters kept)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", default="out/sumo-drivers", help="folder for drivers.json and the per-pair fits "
                                                             "(a rerun resumes; default out/sumo-drivers)")
    p.set_defaults(func=cmd_drivers)


def _check(args) -> None:
    from calibration.readers import parse_lanes  # lazy: pandas + pyarrow (about 0.3 s) only when the command runs  # noqa: PLC0415

    if not (math.isfinite(args.min_duration) and 5.0 <= args.min_duration <= 300.0):
        raise ValueError(f"--min-duration {args.min_duration:g}: must be in [5, 300] s")
    k = args.step / 0.1
    if not (math.isfinite(args.step) and 0.1 - 1e-9 <= args.step <= 1.0 + 1e-9 and abs(k - round(k)) < 1e-6):
        raise ValueError(f"--step {args.step:g}: must be a multiple of the 0.1 s frames in [0.1, 1] s")
    if not 0 <= args.seed < 2**31:
        raise ValueError(f"--seed {args.seed}: must be in [0, 2^31)")
    args.action_steps = _action_steps(args.action_steps or f"{args.step:g}", args.step)
    try:
        parse_lanes(args.lanes)
    except ValueError as e:
        raise ValueError(f"--lanes {args.lanes}: {e}") from None
    if not 2 <= args.types <= 1000:
        raise ValueError(f"--types {args.types}: must be in [2, 1000]")
    if not 0 <= args.draw_seed < 2**31:
        raise ValueError(f"--draw-seed {args.draw_seed}: must be in [0, 2^31)")
    if args.scenario_out is None and args.scenario_draw != "once":
        raise ValueError(f"--scenario-draw {args.scenario_draw}: needs --scenario-out (the scenario it draws)")
    if args.scenario_out is None and args.scenario_population != "lognormal":
        raise ValueError(f"--scenario-population {args.scenario_population}: needs --scenario-out (the scenario it "
                         "draws)")
    if args.scenario_out is None and args.scenario_noise != "none":
        raise ValueError(f"--scenario-noise {args.scenario_noise}: needs --scenario-out (the scenario it drives)")
    if args.scenario_out is None and args.scenario_median is not None:
        raise ValueError(f"--scenario-median {args.scenario_median}: needs --scenario-out (the scenario it draws)")
    if args.scenario_median is not None:
        if args.scenario_population != "lognormal":
            raise ValueError(f"--scenario-median {args.scenario_median}: needs --scenario-population lognormal "
                             "(the fitted drivers themselves have no median to move)")
        args.scenario_median = _scenario_median(args.scenario_median)
    if args.scenario_out is not None:
        if not args.scenario_out.endswith(".json") or Path(args.scenario_out).is_dir():
            raise ValueError(f"--scenario-out {args.scenario_out}: must name a .json file")
        if not Path(args.scenario_out).resolve().parent.is_dir():
            raise ValueError(f"--scenario-out {args.scenario_out}: its folder does not exist")
        if args.base is not None:
            from cosim.sumo.scenarios import scenario_names, scenario_file  # lazy: the SUMO plant module only when a scenario is written  # noqa: PLC0415
            try:
                scenario_file(args.base)
            except ValueError:
                raise ValueError(f"--base {args.base}: not a SUMO scenario ({', '.join(scenario_names())}, "
                                 "or a scenario .json file)") from None
        if args.model not in ("all", args.scenario_model):
            raise ValueError(f"--scenario-model {args.scenario_model} needs --model {args.scenario_model} or all")
        args.scenario_noise = _scenario_noise(args.scenario_noise)
        if args.scenario_noise != "none" and args.scenario_model != "idm":
            raise ValueError("--scenario-noise: the headway noise drives IDM drivers (--scenario-model idm)")
    if args.data is not None and Path(args.data).is_dir():
        raise ValueError(f"{args.data}: is a directory, not a trajectory table")
    if args.data is not None and not Path(args.data).is_file():
        raise FileNotFoundError(f"{args.data}: no such file")


def _scenario_noise(text: str):
    """'none', 'fitted' or a HeadwayNoise from 'SIGMA,CORRELATION'."""
    if text in ("none", "fitted"):
        return text
    from calibration.cf_noise import HeadwayNoise  # lazy: numba (calibration.cf_models) only when the command runs  # noqa: PLC0415
    try:
        sigma, corr = (float(t) for t in text.split(","))
    except ValueError:
        raise ValueError(f"--scenario-noise {text}: must be none, fitted or SIGMA,CORRELATION (e.g. 0.1,5)") from None
    try:
        return HeadwayNoise(sigma, corr)
    except ValueError as e:
        raise ValueError(f"--scenario-noise {text}: {e}") from None


def _scenario_median(text: str) -> dict[str, float]:
    """{parameter: median} from 'PARAM=VALUE[,PARAM=VALUE]' (values positive, in the parameter's units)."""
    out = {}
    for item in text.split(","):
        name, _, value = item.partition("=")
        try:
            v = float(value)
        except ValueError:
            v = math.nan
        if not name.strip() or not (math.isfinite(v) and v > 0):
            raise ValueError(f"--scenario-median {text}: must be PARAM=VALUE pairs with positive values, e.g. "
                             "tau=1.07") from None
        out[name.strip()] = v
    return out


def _action_steps(text: str, step: float) -> tuple[float, ...]:
    try:
        values = tuple(float(t) for t in text.split(","))
    except ValueError:
        raise ValueError(f"--action-steps {text}: must be comma-separated numbers of seconds") from None
    for a in values:
        k = a / step
        if not (math.isfinite(a) and step - 1e-9 <= a <= 3.0 + 1e-9 and abs(k - round(k)) < 1e-6):
            raise ValueError(f"--action-steps {text}: {a:g} must be a multiple of --step {step:g} s in "
                             f"[{step:g}, 3] s")
    return values


def cmd_drivers(args) -> int:
    from calibration.cf_fit import DEFAULT_SETUPS  # lazy: numba (calibration.cf_models) only when the command runs  # noqa: PLC0415
    from calibration.drivers import calibrate_drivers  # lazy: scipy.optimize + pandas only when the command runs  # noqa: PLC0415

    _check(args)
    models = ("idm", "w99") if args.model == "all" else (args.model,)
    data = args.data or str(SHIPPED)
    setups = {m: replace(s, objective=args.objective) for m, s in DEFAULT_SETUPS.items()}
    try:
        rep = calibrate_drivers(data, models, min_duration=args.min_duration, step=round(args.step, 1),
                                lanes=args.lanes, seed=args.seed, out=args.out, action_steps=args.action_steps,
                                setups=setups, population_fit=args.population_fit)
    except KeyboardInterrupt:
        raise KeyboardInterrupt(f"interrupted; the pairs fitted so far are kept in {args.out}/fits-*.jsonl, "
                                "the same command resumes from them") from None
    if args.scenario_out is not None:
        rep["scenario_out"] = _write_scenario(args, rep)
    if args.json:
        print(dumps(rep))
        return 0
    print(format_report(rep))
    if args.scenario_out is not None:
        drawn = f"seed {args.draw_seed}" if args.scenario_draw == "once" else "afresh for every run"
        print(f"\nscenario {args.scenario_out}: {args.types} {args.scenario_model.upper()} driver types drawn "
              f"({drawn}) into {rep['scenario_out']['base']}; next: cosim sumo-calibrate --scenario "
              f"{args.scenario_out}")
    return 0


def _write_scenario(args, rep: dict) -> dict:
    """--scenario-out: the base scenario with the drivers drawn from the fitted population."""
    from cosim.sumo.drivers import drivers_scenario  # lazy: the SUMO plant module only when a scenario is written  # noqa: PLC0415
    from cosim.sumo.scenarios import DEFAULT_SCENARIO, read_scenario  # lazy: the SUMO plant module only when a scenario is written  # noqa: PLC0415

    base = read_scenario(args.base or DEFAULT_SCENARIO)
    name = Path(args.scenario_out).stem
    d = drivers_scenario(base, rep, args.scenario_model, args.types, args.draw_seed, name,
                         noise=None if args.scenario_noise == "none" else args.scenario_noise,
                         per_run=args.scenario_draw == "per-run", population=args.scenario_population,
                         medians=_checked_medians(args, rep))
    write_json(args.scenario_out, d, indent=1)
    return {"path": args.scenario_out, "base": base["name"], "types": args.types}


def _checked_medians(args, rep: dict) -> dict[str, float] | None:
    """--scenario-median against the fitted population (its parameters and the 95 % intervals of their medians)."""
    from calibration.cf_fit import recentred  # lazy: numba (calibration.cf_models) only when a scenario is written  # noqa: PLC0415

    if args.scenario_median is None:
        return None
    text = ",".join(f"{k}={v:g}" for k, v in args.scenario_median.items())
    pop = rep["models"][args.scenario_model]["population"]
    try:
        recentred(pop, args.scenario_median)
    except ValueError as e:
        raise ValueError(f"--scenario-median {text}: {e}") from None
    return args.scenario_median


def _noise_lines(nz: dict) -> list[str]:
    n, det = nz["noise"], nz["deterministic"]
    rec = ", ".join(f"{a:.2f}" for a in nz["recorded_accel_acf"])
    lines = [f"headway noise: sigma {n['sigma']:.3f} (std of log tau), correlation {n['correlation_s']:g} s, a new value "
             f"every {n['period_s']:g} s; without it the acceleration spread is {det['median_accel_spread_ratio']:.3f} "
             f"of the recorded one (autocorrelation RMS distance {det['acf_rms_distance']:.3f}, spacing RMSE "
             f"{det['median_spacing_rmse_m']:.2f} m); recorded acceleration autocorrelation at {', '.join(f'{x:g}' for x in nz['acf_lags_s'])} s: "
             f"{rec}",
             "correlation (s)  sigma  spread ratio  autocorrelation RMS distance  median spacing RMSE (m)"]
    lines += [f"{c['correlation_s']:15g}  {c['sigma']:5.3f}  {c['median_accel_spread_ratio']:12.3f}  "
              f"{c['acf_rms_distance']:28.3f}  {c['median_spacing_rmse_m']:23.2f}" for c in nz["candidates"]]
    return lines


def _hierarchical_line(pop: dict) -> str:
    em = pop["em"]
    sds = ", ".join(f"{n} {em['log_sd'][n]:.3f} ({em['independent_log_sd'][n]:.3f})" for n in pop["parameters"])
    state = "converged" if em["converged"] else f"not converged to {em['tolerance']:g}"
    return (f"population estimated hierarchically ({em['rounds']} EM rounds, {state}; independent residuals per "
            f"pair, median {em['effective_samples']['median']:.1f}): std of log, hierarchical (independent fits): {sds}")


def format_report(rep: dict) -> str:
    pr = rep["pairs"]
    lines = [f"car-following calibration on {rep['data']}",
             f"pairs: {pr['follower_runs_with_leader']} follower runs behind one leader ({pr['source_of_leaders']}), "
             f"{pr['long_enough']} of at least {pr['min_duration_s']:g} s, {pr['kept']} kept "
             f"(leader not observed throughout: {pr['leader_not_observed_throughout']}, "
             f"not directly ahead: {pr['leader_not_directly_ahead']})"]
    for name, m in rep["models"].items():
        fit, cv, pop = m["fit"], m["cross_validation"], m["population"]
        lines.append(f"\n{name} at step {m['setup']['step_s']:g} s, action step {m['setup']['action_step_s']:g} s, "
                     f"measure of fit {m['setup'].get('measure', 'spacing')}: "
                     "per-driver spacing RMSE median "
                     f"{fit['median_spacing_rmse_m']:.2f} m ({fit['median_spacing_nrmse_pct']:.1f} % of the mean "
                     f"spacing); one set on the held-out half {cv['held_out_median_spacing_rmse_m']:.2f} m "
                     f"({cv['held_out_median_spacing_nrmse_pct']:.1f} %)")
        if len(m.get("action_steps", ())) > 1:
            lines.append("action step (s)  median spacing RMSE (m)  acceleration spread, model / recorded follower")
            lines += [f"{r['action_step_s']:15g}  {r['median_spacing_rmse_m']:23.3f}  "
                      + ("-" if r["median_accel_spread_ratio"] is None else f"{r['median_accel_spread_ratio']:.3f}")
                      for r in m["action_steps"]]
        lines.append(f"{'parameter':12s} {'median':>8s} {'q25':>8s} {'q75':>8s} {'bounds':>14s} {'sensitivity':>11s}")
        for p in pop["parameters"]:
            q, (lo, hi) = pop["quantiles"][p], pop["bounds"][p]
            lines.append(f"{p:12s} {q['q50']:8.2f} {q['q25']:8.2f} {q['q75']:8.2f} {f'[{lo:g}, {hi:g}]':>14s} "
                         f"{fit['median_sensitivity'][p]:11.3f}")
        lines.append(f"fixed: {', '.join(f'{k} {v:g}' for k, v in pop['fixed'].items()) or 'none'}; "
                     f"pairs with a parameter at a bound: {fit['pairs_at_a_bound']} of {pop['drivers']}")
        if pop.get("estimator") == "hierarchical":
            lines.append(_hierarchical_line(pop))
        if "noise" in m:
            lines += _noise_lines(m["noise"])
    return "\n".join(lines)
