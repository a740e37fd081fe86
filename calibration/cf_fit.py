"""Car-following calibration on leader-follower pairs: per-driver fits, the population, hold-out error.

Per pair, the follower model is driven by the leader's recorded trajectory (sampled at SUMO's step
length) from the follower's recorded initial position and speed (``calibration.cf_models``,
SUMO's own IDM and W99 with its step and action-step handling). The measure of fit (``FitSetup.objective``)
is one of

- ``spacing`` (the default): the spacing RMSE over the pair, sqrt(mean (s_sim - s_obs)^2) with s the
  front-to-front spacing (Punzo, Zheng, Montanino 2021 recommend spacing-based measures);
- ``mixed``: spacing and speed together, sqrt(mean (s_sim - s_obs)^2 / mean s_obs^2 + mean (v_sim -
  v_obs)^2 / mean v_obs^2), each error relative to the root mean square of the recorded series (so
  neither unit dominates); it also asks the follower's speed, hence its accelerations, to follow the
  recorded ones.

It is minimised by differential evolution inside the bounds of ``FitSetup`` (scipy, seeded), polished
by L-BFGS-B. Parameters outside ``free`` are held at their ``fixed`` values. Whatever the objective,
the errors reported are the spacing RMSE and the others below.

What is reported per pair: the parameters, the spacing RMSE (m), the same as % of the mean observed
spacing (NRMSE), the speed RMSE, and a sensitivity per parameter: the relative rise of the RMSE when
that parameter alone moves by 10 % of its bound range either way (near 0: a flat direction, the
parameter is not identified by that pair).

The population (``population``): medians and quantiles of each free parameter, and the mean and
covariance of their logarithms (the parameters are positive and skewed), whose correlation matrix is
what a simulated population keeps (``sample_population``).

The hold-out check (``cross_validate``): the pairs are split in two halves by a seeded permutation; one
parameter set is fitted jointly on one half (the measure of fit's square averaged over its pairs) and
its spacing error is measured on the other half, both ways round.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import differential_evolution

from .cf_models import MODELS, simulate_follower
from .cf_pairs import Pair

__all__ = ["FitSetup", "DEFAULT_SETUPS", "OBJECTIVES", "POPULATION_KINDS", "accel_1s", "fit_pair", "fit_joint", "pair_errors", "population", "median_interval", "recentred",
           "sample_population", "cross_validate"]


OBJECTIVES = {"spacing": "spacing RMSE over the pair (front-to-front spacing, every step)",
              "mixed": "spacing and speed errors over the pair, each relative to the recorded series' root mean "
                       "square: sqrt(MSE_s / mean s^2 + MSE_v / mean v^2)"}


@dataclass(frozen=True)
class FitSetup:
    """What is fitted and how: the model, SUMO's step and action step, bounds of the free parameters,
    the measure of fit (``OBJECTIVES``)."""

    model: str
    free: tuple[tuple[str, float, float], ...]  # (name, lower, upper)
    fixed: tuple[tuple[str, float], ...] = ()
    step: float = 0.5
    action_step: float | None = None
    leader_length: float = 5.0
    popsize: int = 15
    maxiter: int = 150
    tol: float = 1e-6
    objective: str = "spacing"

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise ValueError(f"unknown measure of fit {self.objective!r}; allowed: {', '.join(OBJECTIVES)}")
        if self.model not in MODELS:
            raise ValueError(f"unknown car-following model {self.model!r}; allowed: {', '.join(MODELS)}")
        names = MODELS[self.model].params
        for name, lo, hi in self.free:
            if name not in names:
                raise ValueError(f"{self.model}: unknown parameter {name!r}; allowed: {', '.join(names)}")
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"{self.model}: bounds of {name} must be finite with lower < upper")
        for name, _ in self.fixed:
            if name not in names:
                raise ValueError(f"{self.model}: unknown parameter {name!r}; allowed: {', '.join(names)}")
        if not (self.step > 0 and math.isfinite(self.step)):
            raise ValueError(f"step must be a positive number of seconds, got {self.step!r}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _, _ in self.free)

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return [(lo, hi) for _, lo, hi in self.free]

    def theta(self, free_values) -> np.ndarray:
        """The model's full parameter vector: defaults, then the fixed values, then the free ones."""
        m = MODELS[self.model]
        full = dict(zip(m.params, m.defaults))
        full.update(dict(self.fixed))
        full.update(dict(zip(self.names, (float(v) for v in free_values))))
        return np.array([full[n] for n in m.params], dtype=float)

    def digest(self) -> str:
        d = asdict(self)
        if d["objective"] == "spacing":  # the measure every earlier fit log was made with
            del d["objective"]
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:16]


# Bounds: the plausible human range of the literature (Treiber & Kesting 2013, ch. 11-12; the W99
# ranges of PTV's manual and SUMO's documentation), wide enough that a fit pressing a bound says so.
DEFAULT_SETUPS = {
    "idm": FitSetup("idm", free=(("accel", 0.2, 4.0), ("tau", 0.1, 3.0), ("minGap", 0.3, 8.0)),
                    fixed=(("decel", 2.0), ("delta", 4.0), ("desiredSpeed", 30.0))),
    "w99": FitSetup("w99", free=(("minGap", 0.5, 8.0), ("cc1", 0.2, 3.0), ("cc2", 0.0, 15.0),
                                  ("cc4", -2.0, -0.05), ("cc7", 0.05, 1.5), ("cc8", 0.5, 5.0)),
                    fixed=(("desiredSpeed", 30.0),)),
}


def _arrays(pair: Pair, setup: FitSetup) -> tuple[np.ndarray, ...]:
    p = pair.at_step(setup.step)
    return p.x_leader, p.v_leader, p.x_follower, p.v_follower


def _simulate(setup: FitSetup, free_values, arrays: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    xl, vl, xf, vf = arrays
    return simulate_follower(setup.model, setup.theta(free_values), xl, vl, float(xf[0]), float(vf[0]),
                             setup.step, leader_length=setup.leader_length, action_step=setup.action_step)


def simulate_pair(setup: FitSetup, free_values, pair: Pair) -> tuple[np.ndarray, np.ndarray]:
    """The follower's simulated position and speed at the pair's samples every ``setup.step`` s."""
    return _simulate(setup, free_values, _arrays(pair, setup))


def accel_1s(v: np.ndarray, step: float) -> np.ndarray:
    """The speed differences over 1 s (m/s^2) of speeds every ``step`` s, the accelerations of ``cosim
    sumo-realism``."""
    k = max(1, int(round(1.0 / step)))
    return v[k:] - v[:-k]


def _accel_1s_std(v: np.ndarray, step: float) -> float:
    """Std of ``accel_1s`` (the acceleration spread); NaN for a series shorter than 1 s and a step."""
    a = accel_1s(v, step)
    return float(np.std(a)) if a.size > 1 else float("nan")


def pair_errors(setup: FitSetup, free_values, pair: Pair) -> dict:
    """Spacing RMSE (m), NRMSE (% of the mean observed spacing), speed RMSE (m/s) of one pair, and the
    acceleration spread of the simulated follower against the recorded one (ratio of the stds of the
    speed differences over 1 s)."""
    arrays = _arrays(pair, setup)
    xl, _, xf, vf = arrays
    x, v = _simulate(setup, free_values, arrays)
    ds = (xl - x)[1:] - (xl - xf)[1:]
    rmse = float(np.sqrt(np.mean(ds * ds)))
    real = _accel_1s_std(vf, setup.step)
    return {"spacing_rmse_m": rmse, "spacing_nrmse_pct": 100.0 * rmse / float(np.mean((xl - xf)[1:])),
            "speed_rmse_m_s": float(np.sqrt(np.mean((v - vf)[1:] ** 2))),
            "min_gap_m": float(np.min(xl - x - setup.leader_length)),
            "accel_spread_ratio": _accel_1s_std(v, setup.step) / real if real > 0 else float("nan")}


def _sse(setup: FitSetup, data: list[tuple[np.ndarray, ...]]):
    """The squared measure of fit (``setup.objective``) of one parameter vector over ``data``, averaged
    over its pairs."""
    model, step, ll, act = setup.model, setup.step, setup.leader_length, setup.action_step
    mixed = setup.objective == "mixed"
    # per pair: the weights of the spacing and the speed errors (1 and 0 for the spacing RMSE)
    weights = [(1.0 / float(np.mean((xl - xf)[1:] ** 2)), 1.0 / float(np.mean(vf[1:] ** 2))) if mixed else (1.0, 0.0)
               for xl, _, xf, vf in data]

    def cost(free_values) -> float:
        theta = setup.theta(free_values)
        total = 0.0
        for (xl, vl, xf, vf), (ws, wv) in zip(data, weights):
            x, v = simulate_follower(model, theta, xl, vl, xf[0], vf[0], step, leader_length=ll, action_step=act)
            d = x[1:] - xf[1:]
            total += ws * float(d @ d) / d.size
            if wv:
                e = v[1:] - vf[1:]
                total += wv * float(e @ e) / e.size
        return total / len(data)
    return cost


def _minimise(setup: FitSetup, cost, seed: int) -> tuple[np.ndarray, int]:
    res = differential_evolution(cost, setup.bounds, seed=seed, popsize=setup.popsize, maxiter=setup.maxiter,
                                 tol=setup.tol, polish=True, init="sobol", updating="immediate")
    return np.asarray(res.x, dtype=float), int(res.nfev)


def _sensitivity(setup: FitSetup, cost, best: np.ndarray) -> dict:
    """Per free parameter: the relative rise of the RMSE when it moves 10 % of its range either way."""
    base = math.sqrt(max(cost(best), 1e-18))
    out = {}
    for i, (name, lo, hi) in enumerate(setup.free):
        rises = []
        for sign in (-1.0, 1.0):
            trial = best.copy()
            trial[i] = min(hi, max(lo, best[i] + sign * 0.1 * (hi - lo)))
            if trial[i] != best[i]:
                rises.append(math.sqrt(cost(trial)) / base - 1.0)
        out[name] = float(min(rises)) if rises else 0.0
    return out


def fit_pair(setup: FitSetup, pair: Pair, seed: int = 0) -> dict:
    """One driver's parameters (global search inside the bounds) and its fit errors."""
    cost = _sse(setup, [_arrays(pair, setup)])
    best, nfev = _minimise(setup, cost, seed)
    return {"follower": pair.follower, "leader": pair.leader, "lane": pair.lane,
            "duration_s": pair.duration, "mean_spacing_m": float(np.mean(pair.spacing)),
            "mean_speed_m_s": float(np.mean(pair.v_follower)),
            "params": dict(zip(setup.names, best.tolist())), "evaluations": nfev,
            "at_bound": [n for (n, lo, hi), b in zip(setup.free, best) if min(b - lo, hi - b) < 1e-3 * (hi - lo)],
            "sensitivity": _sensitivity(setup, cost, best), **pair_errors(setup, best, pair)}


def fit_joint(setup: FitSetup, pairs: list[Pair], seed: int = 0) -> dict:
    """One parameter set for all ``pairs`` (the measure of fit's square averaged over the pairs)."""
    best, nfev = _minimise(setup, _sse(setup, [_arrays(p, setup) for p in pairs]), seed)
    return {"params": dict(zip(setup.names, best.tolist())), "evaluations": nfev, "pairs": len(pairs)}


def _error_summary(setup: FitSetup, params: dict, pairs: list[Pair]) -> dict:
    free = [params[n] for n in setup.names]
    errs = [pair_errors(setup, free, p) for p in pairs]
    return {"median_spacing_rmse_m": float(np.median([e["spacing_rmse_m"] for e in errs])),
            "median_spacing_nrmse_pct": float(np.median([e["spacing_nrmse_pct"] for e in errs])),
            "pairs": len(pairs)}


def cross_validate(setup: FitSetup, pairs: list[Pair], seed: int = 0) -> dict:
    """Fit one parameter set on each half of the pairs; its error on the half it did not see."""
    order = np.random.default_rng(seed).permutation(len(pairs))
    halves = [[pairs[i] for i in order[: len(pairs) // 2]], [pairs[i] for i in order[len(pairs) // 2:]]]
    folds = []
    for k in (0, 1):
        fit = fit_joint(setup, halves[k], seed)
        folds.append({"fitted_on": len(halves[k]), "params": fit["params"],
                      "train": _error_summary(setup, fit["params"], halves[k]),
                      "held_out": _error_summary(setup, fit["params"], halves[1 - k])})
    return {"seed": seed, "folds": folds,
            "held_out_median_spacing_rmse_m": float(np.mean([f["held_out"]["median_spacing_rmse_m"] for f in folds])),
            "held_out_median_spacing_nrmse_pct": float(np.mean([f["held_out"]["median_spacing_nrmse_pct"]
                                                                for f in folds]))}


def population(setup: FitSetup, fits: list[dict]) -> dict:
    """Medians, quantiles and the log-normal fit (mean, covariance, correlations) of the free parameters."""
    names = setup.names
    values = np.array([[f["params"][n] for n in names] for f in fits], dtype=float)
    shift = np.array([0.0 if lo > 0 else (1.0 - lo) for _, lo, _ in setup.free])  # log of (value + shift)
    logs = np.log(values + shift)
    cov = np.cov(logs, rowvar=False) if len(fits) > 1 else np.zeros((len(names), len(names)))
    sd = np.sqrt(np.diag(cov))
    corr = cov / np.outer(np.where(sd > 0, sd, 1.0), np.where(sd > 0, sd, 1.0))
    q = np.quantile(values, [0.1, 0.25, 0.5, 0.75, 0.9], axis=0)
    return {"parameters": list(names), "drivers": len(fits),
            "median": dict(zip(names, q[2].tolist())),
            "quantiles": {n: dict(zip(("q10", "q25", "q50", "q75", "q90"), q[:, i].tolist()))
                          for i, n in enumerate(names)},
            "log_shift": dict(zip(names, shift.tolist())), "log_mean": dict(zip(names, logs.mean(axis=0).tolist())),
            "log_cov": cov.tolist(), "correlation": corr.tolist(),
            "bounds": {n: [lo, hi] for n, lo, hi in setup.free}, "fixed": dict(setup.fixed),
            "values": values.tolist()}


def median_interval(pop: dict, name: str, z: float = 1.96) -> tuple[float, float]:
    """The interval (95 % for z = 1.96) that a log-normal population's drivers give for its median of
    ``name``: exp(log mean -+ z sd / sqrt(drivers)) - shift (the standard error of the log mean over the
    fitted drivers)."""
    i = pop["parameters"].index(name)
    half = z * math.sqrt(pop["log_cov"][i][i] / pop["drivers"])
    mu, shift = pop["log_mean"][name], pop["log_shift"][name]
    return math.exp(mu - half) - shift, math.exp(mu + half) - shift


def recentred(pop: dict, medians: dict[str, float]) -> dict:
    """The log-normal population ``pop`` with the medians of some parameters set to ``medians`` (its log
    means moved, its spread and correlations kept); each new median must lie within ``median_interval``
    (the data pin the median only that far) and the population must be a log-normal one."""
    if pop.get("kind", "lognormal") != "lognormal":
        raise ValueError("an empirical population (the fitted drivers themselves) has no median to set")
    out = {**pop, "log_mean": dict(pop["log_mean"]), "median": dict(pop["median"])}
    for name, value in medians.items():
        if name not in pop["parameters"]:
            raise ValueError(f"median of {name}: not a parameter of the population ({', '.join(pop['parameters'])})")
        lo, hi = median_interval(pop, name)
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"median of {name} = {value:g}: outside [{lo:.3f}, {hi:.3f}], the 95 % interval the "
                             f"{pop['drivers']} fitted drivers give for it (fitted {pop['median'][name]:.3f})")
        out["log_mean"][name] = math.log(value + pop["log_shift"][name])
        out["median"][name] = float(value)
    return out


POPULATION_KINDS = ("lognormal", "empirical")


def sample_population(pop: dict, n: int, seed: int) -> list[dict]:
    """``n`` drivers drawn from the population: from its log-normal fit (correlations kept, clipped to the
    bounds), or, where ``pop["kind"]`` is "empirical", from the fitted drivers themselves (``pop["values"]``,
    one row per driver, drawn with replacement: every dependence between the parameters kept)."""
    names = pop["parameters"]
    if pop.get("kind", "lognormal") == "empirical":
        rows = np.asarray(pop["values"], dtype=float)
        pick = np.random.default_rng(seed).integers(0, len(rows), size=n)
        return [dict(zip(names, rows[i].tolist())) for i in pick]
    mean = np.array([pop["log_mean"][k] for k in names])
    shift = np.array([pop["log_shift"][k] for k in names])
    draws = np.random.default_rng(seed).multivariate_normal(mean, np.array(pop["log_cov"]), size=n,
                                                            method="eigh")
    values = np.exp(draws) - shift
    lo = np.array([pop["bounds"][k][0] for k in names])
    hi = np.array([pop["bounds"][k][1] for k in names])
    values = np.clip(values, lo, hi)
    return [dict(zip(names, row.tolist())) for row in values]
