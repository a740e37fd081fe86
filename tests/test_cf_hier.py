"""The hierarchical driver population: independent residuals per pair, the population of short noisy
pairs recovered closer than the drivers' own fits give it, the command's option and the scenario's record."""

import json

import numpy as np
import pytest

from dataclasses import replace

from calibration.cf_fit import DEFAULT_SETUPS, fit_pair, population
from calibration.cf_hier import _integral_samples, effective_samples, hierarchical_population
from calibration.cf_models import simulate_follower
from calibration.cf_pairs import Pair
from cosim.cli import main

from test_drivers import synthetic_file

SETUP = replace(DEFAULT_SETUPS["idm"], objective="mixed")
TRUE_MEAN = np.log([1.2, 1.2, 2.5])  # accel, tau, minGap
TRUE_SD = 0.25


def test_independent_samples_of_white_and_of_persistent_residuals():
    rng = np.random.default_rng(0)
    white = rng.standard_normal(4000)
    assert 4000 / _integral_samples(white) == pytest.approx(4000, rel=0.1)
    rho, ar = 0.8, np.zeros(4000)
    for k in range(1, ar.size):
        ar[k] = rho * ar[k - 1] + rng.standard_normal()
    # AR(1): samples per independent one (1 + rho) / (1 - rho) = 9
    assert _integral_samples(ar) == pytest.approx((1 + rho) / (1 - rho), rel=0.3)
    assert _integral_samples(np.ones(50)) == 1.0


def _noisy_short_pairs(n: int, seed: int, duration: float = 12.0, noise: float = 0.3):
    """``n`` IDM drivers drawn from a known log-normal, each behind its own oscillating leader for
    ``duration`` s, positions and speeds observed with white noise: pairs too short and noisy to pin a
    driver down. Returns the pairs and the drivers' true log-parameters."""
    rng = np.random.default_rng(seed)
    pairs, truth = [], []
    for i in range(n):
        z = TRUE_MEAN + TRUE_SD * rng.standard_normal(3)
        accel, tau, gap0 = np.exp(z)
        t = np.arange(0.0, duration + 1e-9, 0.1)
        vl = 5.0 + 4.0 * np.cos(2 * np.pi * t / rng.uniform(15, 30) + rng.uniform(0, 2 * np.pi))
        xl = 100.0 + np.concatenate([[0.0], np.cumsum(0.5 * (vl[1:] + vl[:-1]) * 0.1)])
        gap = gap0 + 5.0 + vl[0] * tau * rng.uniform(0.9, 1.3)
        xs, vs = simulate_follower("idm", SETUP.theta([accel, tau, gap0]), xl[::5], vl[::5], xl[0] - gap, vl[0], 0.5)
        xf = np.interp(t, t[::5], xs) + noise * rng.standard_normal(t.size)
        vf = np.interp(t, t[::5], vs) + noise * rng.standard_normal(t.size)
        pairs.append(Pair(i + 1, 1000 + i, 2, t, xf, vf, xl, vl))
        truth.append(z)
    return pairs, np.array(truth)


@pytest.mark.slow
def test_the_population_of_short_noisy_pairs_is_recovered_closer_than_the_drivers_fits_give_it():
    pairs, truth = _noisy_short_pairs(16, seed=1)
    fits = [fit_pair(SETUP, p, seed=i) for i, p in enumerate(pairs)]
    indep, hier = population(SETUP, fits), hierarchical_population(SETUP, fits, pairs)
    true_var = float(np.trace(np.cov(truth, rowvar=False)))
    indep_var, hier_var = float(np.trace(np.array(indep["log_cov"]))), float(np.trace(np.array(hier["log_cov"])))
    assert indep_var > 1.5 * true_var  # the fits' own spread is mostly estimation error ...
    assert abs(hier_var - true_var) < abs(indep_var - true_var)  # ... which the hierarchical estimate takes out
    mean = np.array([hier["log_mean"][n] for n in SETUP.names])
    assert np.all(np.abs(mean - truth.mean(axis=0)) < 0.15)
    assert hier["estimator"] == "hierarchical" and hier["em"]["converged"]
    assert np.array(hier["values"]).shape == (16, 3) and hier["drivers"] == 16
    for n in SETUP.names:
        lo, hi = hier["bounds"][n]
        assert all(lo <= row[SETUP.names.index(n)] <= hi for row in hier["values"])
        q = hier["quantiles"][n]
        assert q["q10"] < q["q25"] < q["q50"] < q["q75"] < q["q90"] and q["q50"] == hier["median"][n]
    assert 1.0 <= hier["em"]["effective_samples"]["median"] <= 24


def test_a_pair_that_pins_its_driver_keeps_its_own_fit():
    pairs, truth = _noisy_short_pairs(4, seed=3, duration=60.0, noise=0.0)
    fits = [{"params": dict(zip(SETUP.names, np.exp(z).tolist()))} for z in truth]
    assert all(effective_samples(SETUP, [f["params"][n] for n in SETUP.names], p) >= 1.0 for p, f in zip(pairs, fits))
    hier = hierarchical_population(SETUP, fits, pairs, max_iter=5)
    assert np.allclose(np.log(np.array(hier["values"])), truth, atol=0.05)


def test_a_hierarchical_population_needs_one_fit_per_pair():
    pairs, truth = _noisy_short_pairs(4, seed=3)
    fits = [{"params": dict(zip(SETUP.names, np.exp(z).tolist()))} for z in truth]
    with pytest.raises(ValueError, match="one fit per pair"):
        hierarchical_population(SETUP, fits[:3], pairs)


def test_the_command_estimates_hierarchically_and_the_scenario_says_so(tmp_path, capsys):
    data = synthetic_file(tmp_path / "syn.csv")
    scen = tmp_path / "hier.json"
    rc = main(["sumo-drivers", str(data), "--model", "idm", "--population-fit", "hierarchical", "--out",
               str(tmp_path / "o"), "--scenario-out", str(scen), "--base", "sumo-ngsim-idm"])
    out = capsys.readouterr().out
    assert rc == 0 and "population estimated hierarchically" in out
    rep = json.loads((tmp_path / "o" / "drivers.json").read_text())
    assert rep["models"]["idm"]["population"]["estimator"] == "hierarchical"
    d = json.loads(scen.read_text())
    assert d["drivers"]["population"]["estimator"] == "hierarchical"
    assert d["drivers"]["made_by"].endswith("--population-fit hierarchical --base sumo-ngsim-idm")
    assert d["drivers"]["population"]["log_cov"] == rep["models"]["idm"]["population"]["log_cov"]
