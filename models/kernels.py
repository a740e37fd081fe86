"""Backstepping kernels Kw(x, s), Kv(x, s) on the triangle 0 <= s <= x <= L.

General kernel equations (spatially varying speeds lambda1(s) > 0, lambda2(x) > 0 and coupling c):

    lambda2(x) Kw_x - lambda1(s) Kw_s - lambda1'(s) Kw = c(s) Kv
    lambda2(x) Kv_x + lambda2(s) Kv_s + lambda2'(s) Kv = 0
    Kw(x, x) = -c(x) / (lambda1(x) + lambda2(x))
    Kv(x, 0) = (lambda1(0) q_bc / lambda2(0)) Kw(x, 0)

(uniform coefficients reduce them to docs/theory.md section 3; q_bc = -r = -lambda2/v* gives Kv(x, 0) = -Kw(x, 0)).
The numerical solver (solve_kernels) integrates along both characteristic families, which reduces the
problem to one Volterra equation on the boundary s = 0, solved as a sparse linear system; all steps are
vectorized over the nodes of the triangle.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Union

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .fd import DesignModel

Coef = Union[float, np.ndarray, Callable[[np.ndarray], np.ndarray]]


@dataclass(frozen=True)
class Kernels:
    """Kernels on the grid x_i = i L/N: Kw[i, j] = Kw(x_i, x_j) for j <= i (NaN above the diagonal)."""

    L: float
    Kw: np.ndarray
    Kv: np.ndarray

    @property
    def N(self) -> int:
        return self.Kw.shape[0] - 1

    @property
    def grid(self) -> np.ndarray:
        return np.linspace(0.0, self.L, self.N + 1)

    def at_outlet(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Kw(L, s), Kv(L, s) interpolated (linearly, second order) at the points s (m)."""
        g = self.grid
        return np.interp(s, g, self.Kw[-1]), np.interp(s, g, self.Kv[-1])

    def max_abs(self) -> float:
        return float(max(np.nanmax(np.abs(self.Kw)), np.nanmax(np.abs(self.Kv))))


def closed_form(model: DesignModel, N: int) -> Kernels:
    """Exact kernels of the uniform case on the (N+1) x (N+1) grid (NaN above the diagonal)."""
    g = np.linspace(0.0, model.L, N + 1)
    X, S = np.meshgrid(g, g, indexing="ij")
    lower = S <= X + 1e-12 * model.L
    k0 = 1.0 / (model.tau * (model.lambda1 + model.lambda2))
    Kw = np.where(lower, k0 * np.exp(-S / (model.tau * model.eq.v_star)), np.nan)
    Kv = np.where(lower, -k0, np.nan)
    return Kernels(model.L, Kw, Kv)


def closed_form_outlet(model: DesignModel, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact Kw(L, s), Kv(L, s) of the uniform case at the points s (m)."""
    k0 = 1.0 / (model.tau * (model.lambda1 + model.lambda2))
    s = np.asarray(s, dtype=float)
    return k0 * np.exp(-s / (model.tau * model.eq.v_star)), np.full_like(s, -k0)


def _on_grid(name: str, f: Coef, g: np.ndarray) -> np.ndarray:
    if callable(f):
        a = np.asarray(f(g), dtype=float)
    else:
        a = np.asarray(f, dtype=float)
    a = np.broadcast_to(a, g.shape).astype(float) if a.ndim == 0 else a
    if a.shape != g.shape:
        raise ValueError(f"coefficient {name} has shape {a.shape}, expected {g.shape} (the grid)")
    if not np.isfinite(a).all():
        raise ValueError(f"coefficient {name} has non-finite values")
    return a


def _as_function(name: str, f: Coef, L: float, N: int) -> Callable[[np.ndarray], np.ndarray]:
    """A coefficient as a vectorized function of x (m): callables as they are, constants, or
    arrays given on the grid x_i = i L/N (linear interpolation)."""
    if callable(f):
        return lambda x: np.broadcast_to(np.asarray(f(x), dtype=float), np.shape(x))
    a = np.asarray(f, dtype=float)
    if a.ndim == 0:
        if not np.isfinite(a):
            raise ValueError(f"coefficient {name} is not finite: {float(a)!r}")
        val = float(a)
        return lambda x: np.full(np.shape(x), val)
    g = np.linspace(0.0, L, N + 1)
    a = _on_grid(name, a, g)
    return lambda x: np.interp(x, g, a)


def _cumulative(f: np.ndarray, h: float) -> np.ndarray:
    """Cumulative trapezoid integral of samples f on a uniform grid, starting at 0."""
    out = np.empty_like(f)
    out[0] = 0.0
    np.cumsum(0.5 * h * (f[1:] + f[:-1]), out=out[1:])
    return out


def solve_kernels(L: float, N: int, lambda1: Coef, lambda2: Coef, c: Coef, q_bc: float,
                  quad_points: int = 8, table_factor: int = 4) -> Kernels:
    """Solve the general kernel equations on the triangle by the method of characteristics.

    lambda1, lambda2, c: constants, arrays on the grid x_i = i L/N, or vectorized callables of x (m).
    q_bc: the inlet coupling of w(0) = q_bc z(0) (q_bc = -lambda2/v* for the ARZ model).

    Along dx/ds = -lambda2(x)/lambda1(s) the quantity lambda1(s) Kw changes by -c(s) Kv ds, and
    along dx/ds = lambda2(x)/lambda2(s) the quantity lambda2(s) Kv is constant. With the travel times
    phi(x) = int_0^x 1/lambda2, psi(s) = int_0^s 1/lambda1 and chi = phi + psi, both families are
    explicit, and everything reduces to one linear Volterra equation of the second kind for
    k0(x) = Kw(x, 0):

        lambda1(0) k0(x) = lambda1(x_d) Kw(x_d, x_d)
                           + mu lambda2(0) int_0^{x_d} c(s) k0(phi^-1(phi(x) - chi(s))) / lambda2(s) ds,

    x_d = chi^-1(phi(x)), mu = lambda1(0) q_bc / lambda2(0). It is discretized with Gauss-Legendre
    quadrature and linear interpolation of k0 (second order), solved as one sparse system, and the
    kernels on the whole triangle follow from k0 by the same quadrature, vectorized over all nodes.
    """
    if not (np.isfinite(L) and L > 0):
        raise ValueError(f"L must be positive, got {L!r}")
    if int(N) != N or N < 4:
        raise ValueError(f"N must be an integer >= 4, got {N!r}")
    N = int(N)
    h = L / N
    g = np.linspace(0.0, L, N + 1)
    f1 = _as_function("lambda1", lambda1, L, N)
    f2 = _as_function("lambda2", lambda2, L, N)
    fc = _as_function("c", c, L, N)
    # travel-time tables on a finer grid (exact for uniform speeds)
    nf = table_factor * N
    gf = np.linspace(0.0, L, nf + 1)
    l1f, l2f = f1(gf), f2(gf)
    if not (np.isfinite(l1f).all() and np.isfinite(l2f).all() and np.isfinite(fc(gf)).all()):
        raise ValueError("kernel coefficients must be finite on [0, L]")
    if l1f.min() <= 0 or l2f.min() <= 0:
        raise ValueError("lambda1 and lambda2 must be positive on [0, L] (congested regime)")
    if np.ndim(lambda1) == 0 and np.ndim(lambda2) == 0 and not callable(lambda1) and not callable(lambda2):
        # uniform speeds: the travel times are linear (same maps as the tables, without lookups)
        a2, a12 = 1.0 / float(lambda2), 1.0 / float(lambda1) + 1.0 / float(lambda2)
        phi = lambda x: x * a2  # noqa: E731
        phi_inv = lambda t: np.clip(t / a2, 0.0, L)  # noqa: E731
        chi = lambda x: x * a12  # noqa: E731
        chi_inv = lambda t: np.clip(t / a12, 0.0, L)  # noqa: E731
    else:
        phi_t = _cumulative(1.0 / l2f, L / nf)
        chi_t = phi_t + _cumulative(1.0 / l1f, L / nf)
        phi = lambda x: np.interp(x, gf, phi_t)  # noqa: E731
        phi_inv = lambda t: np.interp(t, phi_t, gf)  # noqa: E731
        chi = lambda x: np.interp(x, gf, chi_t)  # noqa: E731
        chi_inv = lambda t: np.interp(t, chi_t, gf)  # noqa: E731
    l1_0, l2_0 = float(f1(np.zeros(1))[0]), float(f2(np.zeros(1))[0])
    mu = l1_0 * q_bc / l2_0
    xi, wq = _gauss(quad_points)

    def diag_term(xd: np.ndarray) -> np.ndarray:  # lambda1(x_d) Kw(x_d, x_d)
        return -f1(xd) * fc(xd) / (f1(xd) + f2(xd))

    def quadrature(C: np.ndarray, a: np.ndarray, b: np.ndarray):
        """Points, weights and k0-arguments of int_a^b c(s) k0(phi^-1(C - chi(s))) / lambda2(s) ds."""
        s = a[:, None] + (b - a)[:, None] * xi[None, :]
        w = (b - a)[:, None] * wq[None, :] * fc(s) / f2(s)
        y = phi_inv(np.maximum(C[:, None] - chi(s), 0.0))
        return w, y

    # ---- Volterra equation for k0 on the grid ------------------------------------------------
    C0 = phi(g)
    xd0 = chi_inv(C0)
    w0, y0 = quadrature(C0, np.zeros_like(g), xd0)
    cell = np.minimum((y0 / h).astype(np.int64), N - 1)
    frac = y0 / h - cell
    scale = mu * l2_0 / l1_0
    rows = np.repeat(np.arange(N + 1), quad_points)
    A = sp.coo_matrix(
        (np.concatenate([(-scale * w0 * (1.0 - frac)).ravel(), (-scale * w0 * frac).ravel()]),
         (np.concatenate([rows, rows]), np.concatenate([cell.ravel(), cell.ravel() + 1]))),
        shape=(N + 1, N + 1)).tocsc() + sp.identity(N + 1, format="csc")
    k0 = spla.spsolve(A, diag_term(xd0) / l1_0)

    # ---- kernels on the triangle ------------------------------------------------------------
    i_idx, j_idx = np.tril_indices(N + 1)
    x, s = g[i_idx], g[j_idx]
    C = phi(x) + chi(s) - phi(s)  # phi(x) + psi(s)
    xd = np.maximum(chi_inv(C), s)
    w, y = quadrature(C, s, xd)
    G = diag_term(xd) + mu * l2_0 * (w * np.interp(y, g, k0)).sum(axis=1)
    Kw = np.full((N + 1, N + 1), np.nan)
    Kv = np.full((N + 1, N + 1), np.nan)
    Kw[i_idx, j_idx] = G / f1(s)
    Kv[i_idx, j_idx] = mu * l2_0 * np.interp(phi_inv(phi(x) - phi(s)), g, k0) / f2(s)
    return Kernels(float(L), Kw, Kv)


@lru_cache(maxsize=8)
def _gauss(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre points and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(m)
    return 0.5 * (x + 1.0), 0.5 * w


def numerical_kernels(model: DesignModel, N: int = 100) -> Kernels:
    """Numerical kernels of a (uniform) design model."""
    return solve_kernels(model.L, N, model.lambda1, model.lambda2, model.c, -model.r)


def kernel_errors(approx: Kernels, exact: Kernels) -> dict:
    """Max/mean absolute errors on the triangle, and relative to max|K| of the exact kernels."""
    mask = np.isfinite(exact.Kw)
    ew = np.abs(approx.Kw - exact.Kw)[mask]
    ev = np.abs(approx.Kv - exact.Kv)[mask]
    kmax = exact.max_abs()
    e = np.concatenate([ew, ev])
    return {"max_abs_err": float(e.max()), "mean_abs_err": float(e.mean()),
            "max_rel_err": float(e.max() / kmax), "mean_rel_err": float(e.mean() / kmax),
            "max_abs_err_Kw": float(ew.max()), "max_abs_err_Kv": float(ev.max()), "max_abs_K": kmax}


def kernel_residuals(k: Kernels, lambda1: Coef, lambda2: Coef, c: Coef, q_bc: float) -> dict:
    """Residuals of the kernel PDEs (central differences on interior nodes) and both boundary conditions.

    An independent check of a numerical solution: it shrinks at second order as N grows.
    """
    N, g = k.N, k.grid
    h = k.L / N
    l1, l2, cc = (_on_grid(nm, f, g) for nm, f in (("lambda1", lambda1), ("lambda2", lambda2), ("c", c)))
    d1, d2 = np.gradient(l1, h, edge_order=2), np.gradient(l2, h, edge_order=2)
    i, j = np.tril_indices(N, k=-2)
    i, j = i[(i >= 1) & (j >= 1)], j[(i >= 1) & (j >= 1)]
    Kw, Kv = k.Kw, k.Kv
    kwx = (Kw[i + 1, j] - Kw[i - 1, j]) / (2 * h)
    kws = (Kw[i, j + 1] - Kw[i, j - 1]) / (2 * h)
    kvx = (Kv[i + 1, j] - Kv[i - 1, j]) / (2 * h)
    kvs = (Kv[i, j + 1] - Kv[i, j - 1]) / (2 * h)
    r1 = l2[i] * kwx - l1[j] * kws - d1[j] * Kw[i, j] - cc[j] * Kv[i, j]
    r2 = l2[i] * kvx + l2[j] * kvs + d2[j] * Kv[i, j]
    dg = np.arange(N + 1)
    bc1 = Kw[dg, dg] + cc / (l1 + l2)
    bc2 = Kv[:, 0] - (l1[0] * q_bc / l2[0]) * Kw[:, 0]
    return {"pde_w": float(np.abs(r1).max()), "pde_v": float(np.abs(r2).max()),
            "bc_diag": float(np.abs(bc1).max()), "bc_inlet": float(np.abs(bc2).max())}
