"""The drifting headway of IDM drivers: the process, the follower it drives, its calibration on pairs."""

import numpy as np
import pytest

from calibration.cf_fit import DEFAULT_SETUPS
from calibration.cf_models import simulate_follower
from calibration.cf_noise import HeadwayNoise, tau_scales
from calibration.cf_noise_fit import fit_noise
from calibration.cf_pairs import Pair

SETUP = DEFAULT_SETUPS["idm"]
PARAMS = {"accel": 1.2, "tau": 1.4, "minGap": 2.0}


def test_the_process_has_the_stated_spread_and_correlation():
    noise = HeadwayNoise(0.2, 5.0, 1.0)
    s = tau_scales(noise, 400_000, 0.5, np.random.default_rng(1))
    w = np.log(s[::2]) / 0.2  # one value per period
    assert np.all(s[::2] == s[1::2])  # held between updates
    assert np.std(w) == pytest.approx(1.0, abs=0.02)
    assert np.corrcoef(w[1:], w[:-1])[0, 1] == pytest.approx(np.exp(-1.0 / 5.0), abs=0.01)
    assert np.array_equal(s[:1000], tau_scales(noise, 1000, 0.5, np.random.default_rng(1)))  # seeded


def test_unit_multipliers_leave_the_follower_unchanged_and_other_models_refuse_them():
    t = np.arange(0, 40, 0.5)
    vl = 4.5 + 3.5 * np.cos(2 * np.pi * t / 25.0)
    xl = 60 + np.concatenate([[0.0], np.cumsum(vl[1:] * 0.5)])
    th = SETUP.theta([PARAMS[n] for n in SETUP.names])
    a = simulate_follower("idm", th, xl, vl, 35.0, vl[0], 0.5)
    b = simulate_follower("idm", th, xl, vl, 35.0, vl[0], 0.5, tau_scale=np.ones(t.size))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    c = simulate_follower("idm", th, xl, vl, 35.0, vl[0], 0.5, tau_scale=np.full(t.size, 1.3))
    assert np.min(xl - c[0]) > np.min(xl - a[0])  # a longer headway keeps a longer gap
    with pytest.raises(ValueError, match="only IDM"):
        simulate_follower("w99", np.array(DEFAULT_SETUPS["w99"].theta([2, 1.3, 8, -0.25, 0.35, 2])), xl, vl, 35.0,
                          vl[0], 0.5, tau_scale=np.ones(t.size))


@pytest.mark.parametrize("bad", [{"sigma": -0.1, "correlation_s": 5}, {"sigma": 0.1, "correlation_s": 0},
                                 {"sigma": 0.1}, {"sigma": "0.1", "correlation_s": 5},
                                 {"sigma": 0.1, "correlation_s": 5, "tau": 1}])
def test_bad_noise_is_refused(bad):
    with pytest.raises(ValueError, match="headway noise"):
        HeadwayNoise.from_dict(bad)


def _noisy_pairs(noise, n=24, seed=5):
    """Followers driven by IDM with a drifting headway behind a recorded-like leader (0.5 s samples)."""
    rng = np.random.default_rng(seed)
    th = SETUP.theta([PARAMS[k] for k in SETUP.names])
    pairs = []
    for i in range(n):
        t = np.arange(0, 60, 0.5)
        vl = np.clip(6 + 3 * np.sin(2 * np.pi * t / 30 + rng.uniform(0, 6)) + np.cumsum(rng.normal(0, 0.08, t.size)),
                     0.5, None)
        xl = 60 + np.concatenate([[0.0], np.cumsum(vl[1:] * 0.5)])
        x, v = simulate_follower("idm", th, xl, vl, 40.0, vl[0], 0.5, tau_scale=tau_scales(noise, t.size, 0.5, rng))
        pairs.append(Pair(i + 2, 1, 2, t, x, v, xl, vl))
    return pairs


@pytest.mark.parametrize("corr", [2.0, 5.0])
def test_the_noise_of_generated_drivers_is_recovered(corr):
    pairs = _noisy_pairs(HeadwayNoise(0.25, corr, 1.0))
    fits = [{"params": dict(PARAMS)} for _ in pairs]  # the drivers' own parameters
    r = fit_noise(SETUP, fits, pairs, correlations=(1.0, 2.0, 5.0, 10.0), replications=16, seed=2)
    assert r["deterministic"]["median_accel_spread_ratio"] < 0.92  # without the noise the spread falls short
    at_true = [c for c in r["candidates"] if c["correlation_s"] == corr][0]
    assert at_true["median_accel_spread_ratio"] == pytest.approx(1.0, abs=0.02)
    assert at_true["sigma"] == pytest.approx(0.25, rel=0.15)
    if corr == 2.0:  # a short correlation time is identified by the autocorrelation; 5 s and more only weakly
        assert r["noise"] == {"sigma": at_true["sigma"], "correlation_s": 2.0, "period_s": 1.0}
