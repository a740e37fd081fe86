"""The calibration of the drivers' headway noise (``calibration.cf_noise``) on leader-follower pairs.

``fit_noise``: on the pairs and the per-driver IDM fits: for every candidate correlation
time, the sigma at which the simulated followers (behind their recorded leaders, from their recorded
initial states, ``replications`` noise draws each) have the recorded followers' acceleration spread
(median over pairs of the ratio of the stds of the speed differences over 1 s, the statistic of
``cosim sumo-realism``), found by bisection; then the correlation time whose simulated accelerations
have the autocorrelation of the recorded ones (lags 1 to 5 s, mean over pairs) closest in RMS. A method
of simulated moments on the trajectories: two moments of the followers' own accelerations, two
parameters.
"""

from __future__ import annotations

import math

import numpy as np

from .cf_fit import accel_1s
from .cf_models import simulate_follower
from .cf_noise import HeadwayNoise, tau_scales

__all__ = ["fit_noise", "accel_acf", "CORRELATIONS_S", "ACF_LAGS_S"]

CORRELATIONS_S = (2.0, 5.0, 10.0, 20.0)  # candidate correlation times (s)
ACF_LAGS_S = (1.0, 2.0, 3.0, 4.0, 5.0)  # lags of the acceleration autocorrelation compared (s)
SIGMA_MAX = 1.0  # the largest sigma searched (log headway: x 2.7 at one std)


def accel_acf(v: np.ndarray, step: float, lags=ACF_LAGS_S) -> np.ndarray:
    """Autocorrelation of the speed differences over 1 s at ``lags`` (s), the mean removed."""
    a = accel_1s(v, step)
    a = a - a.mean()
    den = float(a @ a)
    out = np.full(len(lags), np.nan)
    for i, lag in enumerate(lags):
        m = int(round(lag / step))
        if den > 0 and m < a.size - 1:
            out[i] = float(a[m:] @ a[:-m]) / den
    return out


def _simulate(setup, params: dict, p, noise: HeadwayNoise | None, rng) -> tuple[np.ndarray, np.ndarray]:
    """The follower of pair p (already at ``setup.step``) with one draw of the noise (None: without)."""
    theta = setup.theta([params[n] for n in setup.names])
    scale = None if noise is None else tau_scales(noise, p.t.size, setup.step, rng)
    return simulate_follower(setup.model, theta, p.x_leader, p.v_leader, float(p.x_follower[0]),
                             float(p.v_follower[0]), setup.step, leader_length=setup.leader_length,
                             action_step=setup.action_step, tau_scale=scale)


def _moments(setup, fits: list[dict], pairs, noise: HeadwayNoise | None, replications: int, seed: int) -> dict:
    """Median spread ratio, mean acceleration autocorrelation and median spacing RMSE of the simulated
    followers (common random numbers: the same seed for every noise setting)."""
    rng = np.random.default_rng(seed)
    ratios, acfs, rmses = [], [], []
    for f, pair in zip(fits, pairs):
        p = pair.at_step(setup.step)
        rec = np.std(accel_1s(p.v_follower, setup.step))
        var, acf, err = 0.0, np.zeros(len(ACF_LAGS_S)), 0.0
        reps = 1 if noise is None or noise.sigma == 0 else replications
        for _ in range(reps):
            x, v = _simulate(setup, f["params"], p, noise, rng)
            var += float(np.var(accel_1s(v, setup.step))) / reps
            acf += accel_acf(v, setup.step) / reps
            err += float(np.sqrt(np.mean((x - p.x_follower)[1:] ** 2))) / reps
        ratios.append(math.sqrt(var) / rec if rec > 0 else math.nan)
        acfs.append(acf)
        rmses.append(err)
    return {"median_accel_spread_ratio": float(np.nanmedian(ratios)), "accel_acf": np.nanmean(acfs, axis=0).tolist(),
            "median_spacing_rmse_m": float(np.median(rmses))}


def _sigma_for_spread(setup, fits, pairs, corr: float, period: float, replications: int, seed: int,
                      iters: int = 12) -> tuple[float, dict]:
    """The sigma at which the median spread ratio is 1 (bisection; SIGMA_MAX when even that falls short:
    the row says so, ``sigma_at_bound``)."""
    lo, hi = 0.0, SIGMA_MAX
    top = _moments(setup, fits, pairs, HeadwayNoise(hi, corr, period), replications, seed)
    if top["median_accel_spread_ratio"] < 1.0:
        return hi, top
    best = top
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        m = _moments(setup, fits, pairs, HeadwayNoise(mid, corr, period), replications, seed)
        if m["median_accel_spread_ratio"] < 1.0:
            lo = mid
        else:
            hi, best = mid, m
    return hi, best


def fit_noise(setup, fits: list[dict], pairs, *, correlations=CORRELATIONS_S, period: float = 1.0,
              replications: int = 16, seed: int = 0) -> dict:
    """The headway noise of the drivers of ``fits`` (their per-pair parameters, in ``pairs`` order).

    Returns the chosen ``noise`` (``HeadwayNoise.to_dict``), the recorded followers' acceleration
    autocorrelation, the deterministic model's moments and one row per candidate correlation time."""
    if setup.model != "idm":
        raise ValueError(f"headway noise is fitted for IDM drivers, not {setup.model}")
    if len(fits) != len(pairs) or not fits:
        raise ValueError("fit_noise needs one fit per pair")
    rec = np.nanmean([accel_acf(p.at_step(setup.step).v_follower, setup.step) for p in pairs], axis=0)
    rows = []
    for corr in correlations:
        sigma, m = _sigma_for_spread(setup, fits, pairs, float(corr), period, replications, seed)
        dist = float(np.sqrt(np.nanmean((np.array(m["accel_acf"]) - rec) ** 2)))
        rows.append({"correlation_s": float(corr), "sigma": sigma, "sigma_at_bound": sigma >= SIGMA_MAX,
                     "acf_rms_distance": dist, **m})
    best = min(rows, key=lambda r: r["acf_rms_distance"])
    det = _moments(setup, fits, pairs, None, 1, seed)
    det["acf_rms_distance"] = float(np.sqrt(np.nanmean((np.array(det["accel_acf"]) - rec) ** 2)))
    return {"noise": HeadwayNoise(best["sigma"], best["correlation_s"], period).to_dict(),
            "method": "per correlation time, the sigma giving the recorded acceleration spread (median spread "
                      "ratio 1); the correlation time whose acceleration autocorrelation (lags 1-5 s) is "
                      "closest to the recorded one",
            "replications": replications, "seed": seed, "acf_lags_s": list(ACF_LAGS_S),
            "recorded_accel_acf": rec.tolist(),
            "deterministic": det, "candidates": rows}
