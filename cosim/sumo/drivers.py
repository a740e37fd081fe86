"""A SUMO driver population drawn from a car-following calibration (``cosim sumo-drivers``).

``population_mix(mix, model, population, n_types, seed)`` draws ``n_types`` drivers from the fitted
log-normal population (``calibration.cf_fit.sample_population``: the correlations of the fitted
parameters kept, clipped to the fit's bounds), makes one SUMO vType per driver (the base car type with
the model and the drawn car-following parameters; desired speeds still from the base type's
speedFactor distribution) and returns the vehicle mix in which every car draws one of them with equal
share (the demand generator draws the type per vehicle from the seeded demand stream). ``run_mix`` is
the mix of one run of a plant whose drivers are drawn afresh for every run (``DriverDraw``: run seed s,
draw seed ``seed_offset + s``). ``provenance`` is what a scenario file records about where the drivers
came from.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calibration.cf_fit import POPULATION_KINDS, median_interval, recentred, sample_population
from calibration.cf_noise import HeadwayNoise
from sumo_net.vtypes import CarVariant, VehicleMix, VehicleType

from .config import DRAW_SEED_OFFSET, DriverDraw, SumoPlantConfig
from .scenarios import scenario_names

__all__ = ["population_mix", "scenario_population", "run_mix", "driver_draw", "provenance", "drivers_scenario", "type_parameter_table", "VTYPE_ATTRIBUTES"]

# The vType attributes each model's fitted parameters set; the rest go to cf_params (SUMO attributes
# specific to the model). W99's CC0 is SUMO's minGap, and SUMO uses cc8 as the acceleration limit.
VTYPE_ATTRIBUTES = {"accel", "decel", "tau", "minGap"}
SUMO_MODEL = {"idm": "IDM", "w99": "W99"}


def _driver_type(base: VehicleType, model: str, params: dict, fixed: dict, name: str,
                 action_step: float | None) -> VehicleType:
    values = {**{k: v for k, v in fixed.items() if k != "desiredSpeed"}, **params}
    if model == "w99" and "cc8" in values:
        values["accel"] = values["cc8"]
    attrs = {k: round(float(v), 4) for k, v in values.items() if k in VTYPE_ATTRIBUTES}
    extra = tuple((k, round(float(v), 4)) for k, v in sorted(values.items()) if k not in VTYPE_ATTRIBUTES)
    return replace(base, id=name, carFollowModel=SUMO_MODEL[model], cf_params=extra, actionStepLength=action_step,
                   **attrs)


def population_mix(mix: VehicleMix, model: str, population: dict, n_types: int, seed: int,
                   action_step: float | None = None) -> VehicleMix:
    """``mix`` with its cars replaced by ``n_types`` drivers drawn from ``population`` (equal shares),
    each acting every ``action_step`` s (SUMO's actionStepLength; None: every simulation step)."""
    if model not in SUMO_MODEL:
        raise ValueError(f"unknown car-following model {model!r}; allowed: {', '.join(SUMO_MODEL)}")
    if not 2 <= n_types <= 1000:
        raise ValueError(f"n_types {n_types}: must be in [2, 1000]")
    draws = sample_population(population, n_types, seed)
    fixed = population.get("fixed", {})
    types = [_driver_type(mix.car, model, d, fixed, f"{model}{i:03d}", action_step) for i, d in enumerate(draws)]
    share = 1.0 / n_types
    variants = tuple(CarVariant(vt, share) for vt in types[1:])
    return replace(mix, car=types[0], variants=variants)


def run_mix(draw: DriverDraw, mix: VehicleMix, seed: int) -> VehicleMix:
    """The vehicle mix of the run with seed ``seed``: ``mix`` with its cars drawn from the population of
    ``draw`` at draw seed ``draw.draw_seed(seed)`` (the base car type, trucks and truck share of ``mix``)."""
    return population_mix(mix, draw.model, draw.population, draw.types, draw.draw_seed(seed), draw.action_step_s)


def driver_draw(drivers: dict, step_length: float, seed_offset: int = DRAW_SEED_OFFSET) -> DriverDraw:
    """The per-run draw of a scenario's ``drivers`` block (its model, population, number of types and
    action step; the action step None where it is the plant's step)."""
    act = drivers.get("action_step_s")
    act = None if act is None else sumo_action_step(act, step_length)
    return DriverDraw(drivers["model"], dict(drivers["population"]), int(drivers["types"]), act, seed_offset)


def scenario_population(fitted: dict, kind: str = "lognormal") -> dict:
    """The population a scenario draws from, out of a report's ``population`` block: its log-normal fit
    (kind "lognormal"), or also the fitted drivers themselves, drawn with replacement ("empirical")."""
    if kind not in POPULATION_KINDS:
        raise ValueError(f"population kind {kind!r}: must be one of {', '.join(POPULATION_KINDS)}")
    pop = {k: fitted[k] for k in ("parameters", "drivers", "median", "log_shift", "log_mean", "log_cov", "bounds",
                                  "fixed")}
    if fitted.get("estimator", "independent") != "independent":
        pop["estimator"] = fitted["estimator"]
    if kind == "empirical":
        if "values" not in fitted:
            raise ValueError("the driver calibration's population has no per-driver values (fit it again for "
                             "an empirical population)")
        pop.update(kind="empirical", values=[[round(float(x), 4) for x in row] for row in fitted["values"]])
    return pop


DEFAULT_TYPES, DEFAULT_DRAW_SEED = 100, 1  # cosim sumo-drivers' defaults of --types and --draw-seed


def provenance(report: dict, model: str, n_types: int, seed: int, kind: str = "lognormal") -> dict:
    """What a scenario file records: the data, the pairs, the fit, the population and the draw."""
    m = report["models"][model]
    cands = ",".join(f"{r['action_step_s']:g}" for r in m.get("action_steps", ())) or f"{_action_step(m['setup']):g}"
    measure = m["setup"].get("measure", "spacing")  # reports made before the measure was a choice: spacing
    return {"model": model, "data": report["data"].split("/")[-1], "pairs": report["pairs"]["kept"],
            "min_duration_s": report["pairs"]["min_duration_s"], "step_s": m["setup"]["step_s"],
            "action_step_s": _action_step(m["setup"]),
            "fit": {k: m["fit"][k] for k in ("median_spacing_rmse_m", "median_spacing_nrmse_pct")},
            "held_out_median_spacing_nrmse_pct": m["cross_validation"]["held_out_median_spacing_nrmse_pct"],
            "population": scenario_population(m["population"], kind),
            "types": n_types, "draw_seed": seed,
            "measure": measure,
            "made_by": f"cosim sumo-drivers --model {model} --min-duration {report['pairs']['min_duration_s']:g} "
                       f"--step {m['setup']['step_s']:g} --action-steps {cands} --seed {report['seed']}"
                       + ("" if measure == "spacing" else f" --objective {measure}")
                       + ("" if kind == "lognormal" else f" --scenario-population {kind}")
                       + ("" if "estimator" not in m["population"] else f" --population-fit {m['population']['estimator']}")
                       + ("" if n_types == DEFAULT_TYPES else f" --types {n_types}")
                       + ("" if seed == DEFAULT_DRAW_SEED else f" --draw-seed {seed}")}


def _recentre(prov: dict, medians: dict[str, float]) -> dict:
    """The provenance with its population's medians set (``recentred``), the fitted ones and their 95 %
    intervals recorded, and the option in its made_by."""
    pop = prov["population"]
    new = recentred(pop, medians)
    new["recentred"] = {k: {"fitted": pop["median"][k], "set": float(v), "interval_95": list(median_interval(pop, k))}
                        for k, v in medians.items()}
    text = ",".join(f"{k}={v:g}" for k, v in medians.items())
    return {**prov, "population": new, "made_by": prov["made_by"] + f" --scenario-median {text}"}


def sumo_action_step(act: float, step_length: float) -> float | None:
    """SUMO's actionStepLength for drivers acting every ``act`` s on a plant stepping ``step_length`` s:
    None where they act every step; refused where ``act`` is not a multiple of the step."""
    k = act / step_length
    if abs(k - round(k)) > 1e-6 or round(k) < 1:
        raise ValueError(f"the drivers' action step {act:g} s is not a multiple of the scenario's step "
                         f"{step_length:g} s")
    return None if round(k) == 1 else float(act)


def _action_step(setup: dict) -> float:
    return setup.get("action_step_s") or setup["step_s"]


def type_parameter_table(mix: VehicleMix) -> dict[str, np.ndarray]:
    """Per car type: its car-following parameters (for checks of what a scenario draws)."""
    rows = [{"accel": vt.accel, "decel": vt.decel, "tau": vt.tau, "minGap": vt.minGap, **dict(vt.cf_params)}
            for vt, _ in mix.car_shares()]
    keys = sorted(set().union(*rows))
    return {k: np.array([r.get(k, np.nan) for r in rows]) for k in keys}


def _base_ref(base: dict) -> str:
    """How ``--base`` names a base scenario: a shipped one by its name, any other by its file."""
    return base["name"] if base["name"] in scenario_names() or "path" not in base else str(base["path"])


def drivers_scenario(base: dict, report: dict, model: str, n_types: int, seed: int, name: str,
                     noise: "str | HeadwayNoise | None" = None, per_run: bool = False,
                     population: str = "lognormal", medians: dict[str, float] | None = None) -> dict:
    """A scenario file's content: ``base`` (a scenario file's dict) with its cars drawn from the
    calibration ``report`` of ``model`` (``population_mix``) and the ``drivers`` provenance block;
    noise: the drivers' headways drift (``driver_noise``), "fitted" (the report's IDM ``noise``) or as
    given; None: fixed headways. per_run: every run draws its own drivers (``DriverDraw``, draw seed
    1000 + the run's seed); the mix keeps the draw at draw seed ``seed``. population: what the drivers are
    drawn from (``scenario_population``: the log-normal fit, or the fitted drivers themselves). medians: the
    log-normal population's medians of some parameters set within the interval the data give for them
    (``recentred``; the fitted ones recorded in the provenance). The provenance's made_by names the base."""
    if model not in report.get("models", {}):
        raise ValueError(f"the driver calibration has no {model!r} fit (it has {', '.join(report.get('models', {}))})")
    cfg = SumoPlantConfig.from_dict(base["config"])
    m = report["models"][model]
    act = sumo_action_step(_action_step(m["setup"]), cfg.step_length)
    prov = provenance(report, model, n_types, seed, population)
    prov["made_by"] += f" --base {_base_ref(base)}"
    if medians:
        prov = _recentre(prov, medians)
    mix = population_mix(cfg.demand.mix, model, prov["population"], n_types, seed, act)
    cfg = replace(cfg, demand=replace(cfg.demand, mix=mix))
    if noise == "fitted":
        if "noise" not in m:
            raise ValueError(f"the driver calibration has no headway noise for {model!r} (fitted for IDM only)")
        cfg = replace(cfg, driver_noise=HeadwayNoise.from_dict(m["noise"]["noise"]))
    elif noise is not None:
        if model != "idm":
            raise ValueError(f"headway noise drives IDM drivers, not {model}")
        cfg = replace(cfg, driver_noise=noise)
    drawn = f"{n_types} types, draw seed {seed}"
    if per_run:
        cfg = replace(cfg, driver_draw=driver_draw(prov, cfg.step_length))
        prov["draw"] = "per run"
        prov["made_by"] += " --scenario-draw per-run"
        drawn = f"{n_types} types drawn afresh for every run, draw seed {DRAW_SEED_OFFSET} + the run's seed"
    desc = (f"{base.get('name', 'the base scenario')} with its cars drawn from a {model.upper()} driver population "
            f"calibrated on {report['pairs']['kept']} leader-follower pairs ({drawn})")
    if population == "empirical":
        desc += "; each type is one of the fitted drivers, drawn with replacement"
    if noise is not None:
        n = cfg.driver_noise
        prov["noise"] = {**n.to_dict(), "source": "fitted on the pairs" if noise == "fitted" else "given"}
        prov["made_by"] += " --scenario-noise " + ("fitted" if noise == "fitted" else f"{n.sigma:g},{n.correlation_s:g}")
        desc += (f"; their headways drift (sigma {n.sigma:g}, correlation {n.correlation_s:g} s, "
                 + ("fitted on the same pairs)" if noise == "fitted" else "given, not fitted)"))
    return {"name": name, "description": desc, "calibration": f"{name}_calibration.json",
            "drivers": prov, "config": cfg.to_dict()}
