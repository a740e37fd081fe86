import numpy as np
import pytest

from models.fd import DesignModel, Equilibrium, Greenshields, ThreeParameter
from models.kernels import (closed_form, closed_form_outlet, kernel_errors, kernel_residuals,
                            numerical_kernels, solve_kernels)

PAPER = DesignModel(Equilibrium(Greenshields(40.0, 0.16), 0.12), 60.0, 500.0)


def test_closed_form_values_and_bound():
    k = closed_form(PAPER, 50)
    assert k.max_abs() == pytest.approx(1.0 / (60 * 30))
    assert np.isnan(k.Kw[0, 1]) and np.isfinite(k.Kw[1, 0])
    kw, kv = closed_form_outlet(PAPER, np.array([0.0, 500.0]))
    assert kw[0] == pytest.approx(1 / 1800) and kw[1] == pytest.approx(np.exp(-500 / 600) / 1800)
    assert np.allclose(kv, -1 / 1800)


def test_closed_form_satisfies_kernel_equations():
    m = PAPER
    for N in (50, 100):
        r = kernel_residuals(closed_form(m, N), m.lambda1, m.lambda2, m.c, -m.r)
        assert r["bc_diag"] < 1e-18 and r["bc_inlet"] < 1e-18
        assert r["pde_w"] < 1e-9 and r["pde_v"] < 1e-18


@pytest.mark.parametrize("model", [PAPER,
                                   DesignModel(Equilibrium(Greenshields(15.0, 0.16), 0.10), 60.0, 500.0),
                                   DesignModel(Equilibrium(ThreeParameter.from_units(1339.38, 16.53, 0.28, 800), 0.32),
                                               60.0, 500.0),
                                   DesignModel(Equilibrium(Greenshields(40.0, 0.16), 0.09), 25.0, 800.0)])
def test_numerical_kernels_match_closed_form(model):
    e = kernel_errors(numerical_kernels(model, 100), closed_form(model, 100))
    assert e["max_rel_err"] <= 1e-4


# a spatially varying case: no closed form; checked by self-convergence and the PDE residual
L = 500.0
VAR = dict(lambda1=lambda x: 10 + 3 * np.sin(np.pi * x / L), lambda2=lambda x: 20 - 5 * x / L,
           c=lambda x: -np.exp(-x / 600) / 60 * (1 + 0.3 * np.cos(x / 100)), q_bc=-2.0)


def test_varying_coefficients_second_order_self_convergence():
    sols = {N: solve_kernels(L, N, **VAR) for N in (50, 100, 200, 400)}
    diffs = []
    for N in (50, 100, 200):
        a, b = sols[N], sols[2 * N]
        d = max(np.nanmax(np.abs(b.Kw[::2, ::2] - a.Kw)), np.nanmax(np.abs(b.Kv[::2, ::2] - a.Kv)))
        diffs.append(d)
    orders = -np.diff(np.log2(diffs))
    assert orders.min() >= 1.8, (diffs, orders)
    # the solution is genuinely non-uniform (not the closed form in disguise)
    assert np.nanstd(sols[100].Kv) > 1e-2 * np.nanmax(np.abs(sols[100].Kv))


def test_varying_coefficients_pde_residual_small_and_shrinking():
    kmax = solve_kernels(L, 100, **VAR).max_abs()
    res = [kernel_residuals(solve_kernels(L, N, **VAR), VAR["lambda1"], VAR["lambda2"], VAR["c"], VAR["q_bc"])
           for N in (100, 400)]
    scale = 20.0 * kmax / L  # size of the terms lambda2 K_x
    for r in res:
        assert r["bc_diag"] < 1e-15 and r["bc_inlet"] < 1e-15
        assert max(r["pde_w"], r["pde_v"]) < 2e-3 * scale
    assert res[1]["pde_w"] < res[0]["pde_w"] / 4 and res[1]["pde_v"] < res[0]["pde_v"] / 2


def test_solver_accepts_arrays_and_constants_alike():
    m = PAPER
    g = np.linspace(0, L, 101)
    a = solve_kernels(L, 100, m.lambda1, m.lambda2, m.c, -m.r)
    b = solve_kernels(L, 100, np.full(101, m.lambda1), np.full(101, m.lambda2), m.c(g), -m.r)
    assert np.nanmax(np.abs(a.Kw - b.Kw)) < 1e-4 * a.max_abs()  # c interpolated from the grid


def test_bad_kernel_inputs_refused():
    with pytest.raises(ValueError, match="positive"):
        solve_kernels(L, 50, -1.0, 20.0, -0.01, -2.0)
    with pytest.raises(ValueError, match="N must be"):
        solve_kernels(L, 2, 10.0, 20.0, -0.01, -2.0)
    with pytest.raises(ValueError, match="shape"):
        solve_kernels(L, 50, np.ones(7), 20.0, -0.01, -2.0)
