"""The driver population estimated hierarchically: per-driver posteriors under a population prior.

``calibration.cf_fit.population`` takes every driver's best fit at face value, so the population's
spread is the drivers' spread plus each fit's estimation error. On short pairs the error dominates: a
10 s pair does not tell a driver's headway apart from its standstill gap, the fit ends anywhere on a
ridge (often at a bound), and the log-normal fitted to such fits is wider than any population of
drivers. The hierarchical estimate separates the two (empirical Bayes, Laplace's approximation, EM):

- the drivers' log-parameters z_i = log(theta_i + shift) are drawn from N(mu, Sigma);
- given z_i, pair i's residuals are Gaussian of unknown variance; with that variance profiled out its
  negative log-likelihood is (n_i / 2) log c_i(z_i), c_i the pair's squared measure of fit
  (``FitSetup.objective``) and n_i the number of independent residuals it holds (``effective_samples``:
  the samples divided by the residuals' integral correlation time, so a slow drift of the spacing
  error counts for what it is, a few independent errors, not one per step);
- E-step: each driver's posterior mode under the current prior (L-BFGS-B from the last mode, inside the
  bounds) and its covariance, the inverse of the Hessian of the negative log-posterior (the likelihood's
  Hessian by central differences, its negative eigenvalues set to 0, plus the prior's precision);
- M-step: mu the mean of the modes, Sigma the mean of their outer deviations plus the posterior
  covariances (the drivers' spread with what each pair could not tell added back, not left out).

Iterated from the independent fits' log-normal until mu and Sigma move by less than ``tol`` (or
``max_iter`` rounds). A driver a pair identifies well keeps its own fit; one it does not is drawn to the
population, and Sigma counts only the spread the pairs support.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.optimize import minimize

from .cf_fit import FitSetup, _arrays, _sse, population, simulate_pair
from .cf_pairs import Pair

__all__ = ["effective_samples", "hierarchical_population"]


def _integral_samples(r: np.ndarray) -> float:
    """Samples of ``r`` per independent one: 1 + 2 * the sum of its autocorrelations up to the first
    negative one (at least 1)."""
    r = r - r.mean()
    c = np.correlate(r, r, "full")[r.size - 1:]
    if c[0] <= 0:
        return 1.0
    c = c / c[0]
    neg = np.flatnonzero(c < 0)
    k = int(neg[0]) if neg.size else c.size
    return max(1.0, 1.0 + 2.0 * float(c[1:k].sum()))


def effective_samples(setup: FitSetup, free_values, pair: Pair) -> float:
    """Independent residuals of ``pair`` at ``free_values``: its samples divided by the integral
    correlation time (in samples) of the spacing residual, or of the speed residual where the measure of
    fit also has one and it is the more persistent; at least 1."""
    xl, _, xf, vf = _arrays(pair, setup)
    x, v = simulate_pair(setup, free_values, pair)
    series = [(x - xf)[1:]] + ([(v - vf)[1:]] if setup.objective == "mixed" else [])
    n = series[0].size
    return max(1.0, n / max(_integral_samples(r) for r in series))


def _hessian(fun, z: np.ndarray, h: float) -> np.ndarray:
    """Central-difference Hessian of ``fun`` at ``z``, projected onto the positive semidefinite cone."""
    d, f0, e = z.size, fun(z), np.eye(z.size) * h
    hess = np.zeros((d, d))
    for a in range(d):
        hess[a, a] = (fun(z + e[a]) - 2.0 * f0 + fun(z - e[a])) / (h * h)
        for b in range(a + 1, d):
            hess[a, b] = hess[b, a] = (fun(z + e[a] + e[b]) - fun(z + e[a] - e[b]) - fun(z - e[a] + e[b])
                                       + fun(z - e[a] - e[b])) / (4.0 * h * h)
    w, vec = np.linalg.eigh(hess)
    return (vec * np.maximum(w, 0.0)) @ vec.T


class _Driver:
    """One pair's negative log-likelihood in log-parameters."""

    def __init__(self, setup: FitSetup, pair: Pair, fit: dict, shift: np.ndarray, lo: np.ndarray, hi: np.ndarray):
        self.cost = _sse(setup, [_arrays(pair, setup)])
        self.shift, self.lo, self.hi = shift, lo, hi
        start = np.array([fit["params"][n] for n in setup.names], dtype=float)
        self.n_eff = effective_samples(setup, start, pair)
        self.z = np.clip(np.log(start + shift), lo + 1e-9, hi - 1e-9)

    def nll(self, z: np.ndarray) -> float:
        theta = np.exp(np.clip(z, self.lo, self.hi)) - self.shift
        return 0.5 * self.n_eff * float(np.log(max(self.cost(theta), 1e-300)))

    def update(self, mu: np.ndarray, prec: np.ndarray, h: float) -> np.ndarray:
        """Posterior mode under N(mu, prec^-1) (kept in ``self.z``) and its Laplace covariance."""
        def post(z):
            d = z - mu
            return self.nll(z) + 0.5 * float(d @ prec @ d)
        res = minimize(post, self.z, method="L-BFGS-B", bounds=list(zip(self.lo, self.hi)))
        self.z = np.asarray(res.x, dtype=float)
        return np.linalg.inv(_hessian(self.nll, self.z, h) + prec)


def hierarchical_population(setup: FitSetup, fits: list[dict], pairs: tuple[Pair, ...] | list[Pair], *,
                            max_iter: int = 300, tol: float = 1e-4, step_log: float = 0.05,
                            progress: Callable[[str], None] | None = None) -> dict:
    """The population of ``fits`` (one per pair of ``pairs``, same order) estimated hierarchically.

    Same keys as ``population`` (its log-normal now the hierarchical mu and Sigma; median and quantiles
    those of that log-normal; ``values`` the drivers' posterior modes) plus ``estimator`` and ``em``
    (rounds, whether it converged, the effective samples per pair, the independent fits' log-std for
    comparison). step_log: the finite-difference step of the Hessians, in log-parameter."""
    if len(fits) != len(pairs) or len(fits) < 4:
        raise ValueError(f"a hierarchical population needs one fit per pair and at least 4 of them "
                         f"(got {len(fits)} fits for {len(pairs)} pairs)")
    indep = population(setup, fits)
    names = setup.names
    shift = np.array([indep["log_shift"][n] for n in names])
    lo = np.log(np.array([b[0] for b in setup.bounds]) + shift)
    hi = np.log(np.array([b[1] for b in setup.bounds]) + shift)
    drivers = [_Driver(setup, p, f, shift, lo, hi) for p, f in zip(pairs, fits)]
    mu = np.array([indep["log_mean"][n] for n in names])
    sigma = np.array(indep["log_cov"], dtype=float) + 1e-6 * np.eye(len(names))
    converged, rounds = False, 0
    for rounds in range(1, max_iter + 1):
        prec = np.linalg.inv(sigma)
        post_cov = [d.update(mu, prec, step_log) for d in drivers]
        z = np.array([d.z for d in drivers])
        mu_new = z.mean(axis=0)
        dev = z - mu_new
        sigma_new = (dev.T @ dev + np.sum(post_cov, axis=0)) / len(drivers)
        change = max(float(np.max(np.abs(mu_new - mu))), float(np.max(np.abs(sigma_new - sigma))))
        mu, sigma = mu_new, sigma_new
        if progress and (rounds == 1 or rounds % 10 == 0):
            progress(f"{setup.model}: hierarchical population, round {rounds}: log-std "
                     + ", ".join(f"{n} {s:.3f}" for n, s in zip(names, np.sqrt(np.diag(sigma))))
                     + f" (change {change:.1e})")
        if change < tol:
            converged = True
            break
    return _report(setup, indep, mu, sigma, np.array([d.z for d in drivers]), shift,
                   np.array([d.n_eff for d in drivers]), rounds, converged, tol)


def _report(setup: FitSetup, indep: dict, mu, sigma, modes, shift, n_eff, rounds: int, converged: bool,
            tol: float) -> dict:
    names = setup.names
    sd = np.sqrt(np.diag(sigma))
    z = {"q10": -1.2815515655446004, "q25": -0.6744897501960817, "q50": 0.0, "q75": 0.6744897501960817,
         "q90": 1.2815515655446004}
    quant = {n: {k: float(np.exp(mu[i] + zk * sd[i]) - shift[i]) for k, zk in z.items()} for i, n in enumerate(names)}
    values = np.exp(modes) - shift
    indep_sd = np.sqrt(np.diag(np.array(indep["log_cov"])))
    return {**indep, "estimator": "hierarchical",
            "median": {n: quant[n]["q50"] for n in names}, "quantiles": quant,
            "log_mean": dict(zip(names, mu.tolist())), "log_cov": sigma.tolist(),
            "correlation": (sigma / np.outer(sd, sd)).tolist(), "values": values.tolist(),
            "em": {"rounds": rounds, "converged": converged, "tolerance": tol,
                   "effective_samples": {k: float(np.quantile(n_eff, q)) for k, q in
                                         (("q10", 0.1), ("median", 0.5), ("q90", 0.9))},
                   "independent_log_sd": dict(zip(names, indep_sd.tolist())),
                   "log_sd": dict(zip(names, sd.tolist()))}}
