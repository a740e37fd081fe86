"""Inlet actuation and the two-sided design (models/two_sided.py): kernels against the closed form and
their convergence order, the finite convergence times on the linearized plant, the nonlinear plant,
and the inlet's limits and hold time in the closed loop."""

import numpy as np
import pytest

from cosim.controllers import make_controller
from cosim.scenarios import get_scenario
from cosim.simulate import simulate
from models.kernels import kernel_errors, kernel_residuals, solve_kernels
from models.two_sided import closed_form_two_sided, convergence_times, numerical_two_sided

L = 500.0
VAR = dict(lambda1=lambda x: 10 + 3 * np.sin(np.pi * x / L), lambda2=lambda x: 20 - 5 * x / L,
           c=lambda x: -np.exp(-x / 600) / 60 * (1 + 0.3 * np.cos(x / 100)), q_bc=0.0)


@pytest.mark.parametrize("scenario", ["paper-nominal", "demand-high", "ngsim-calibrated"])
def test_closed_form_solves_the_two_sided_kernel_equations(scenario):
    m = get_scenario(scenario).model
    k = closed_form_two_sided(m, 200)
    res = kernel_residuals(k, m.lambda1, m.lambda2, m.c, 0.0)
    kmax = k.max_abs()
    assert res["bc_diag"] <= 1e-15 * max(1.0, kmax) and res["bc_inlet"] == 0.0  # Kw(x,x) = -c/(l1+l2), Kv(x,0) = 0
    assert res["pde_w"] <= 1e-4 * kmax / (L / 200) and res["pde_v"] == 0.0  # central differences: O(h^2)
    np.testing.assert_allclose(k.Kw[-1, 0], np.exp(-m.lambda1 * m.L / (m.lambda1 + m.lambda2) / (m.tau * m.eq.v_star))
                               / (m.tau * (m.lambda1 + m.lambda2)), rtol=1e-14)


@pytest.mark.parametrize("scenario", ["paper-nominal", "demand-high", "ngsim-calibrated"])
def test_numerical_two_sided_kernels_match_closed_form(scenario):
    m = get_scenario(scenario).model
    err = kernel_errors(numerical_two_sided(m, 100), closed_form_two_sided(m, 100))
    assert err["max_rel_err"] <= 1e-4, err


def test_two_sided_varying_coefficients_second_order():
    sols = {N: solve_kernels(L, N, **VAR) for N in (50, 100, 200, 400)}
    diffs = []
    for N in (50, 100, 200):
        a, b = sols[N], sols[2 * N]
        diffs.append(np.nanmax(np.abs(a.Kw - b.Kw[::2, ::2])))
    orders = np.log2(np.array(diffs[:-1]) / np.array(diffs[1:]))
    assert orders.min() >= 1.8, orders
    assert np.nanmax(np.abs(sols[400].Kv)) == 0.0  # Kv = 0 whatever the coefficients (Kv(x, 0) = 0)


def _run(name, plant, T=150.0, **kw):
    sc = get_scenario("paper-nominal", plant=plant).with_(T=T, **kw)
    return sc, simulate(sc, make_controller(name, sc))


def _conv(r, thr=1e-2):
    above = np.nonzero(r.rel_norm >= thr)[0]
    return r.t[above[-1] + 1]


def test_two_sided_reaches_the_minimum_time_on_the_linear_plant():
    sc, r = _run("two-sided-backstepping", "linear")
    t_min = convergence_times(sc.model)["two_sided_s"]
    assert t_min == pytest.approx(50.0)
    assert abs(_conv(r) - t_min) <= 5.0 and r.rel_norm[-1] < 1e-5  # measured 49.2 s
    sc, r1 = _run("backstepping", "linear")
    assert _conv(r1) > _conv(r) + 20.0  # one-sided: about 75 s


def test_inlet_alone_reaches_its_own_time_on_the_linear_plant():
    sc, r = _run("vsl-backstepping", "linear")
    t_one = convergence_times(sc.model)["one_sided_s"]
    assert abs(_conv(r) - t_one) <= 5.0, _conv(r)  # measured 74.9 s, theory 75 s
    assert r.q_in_cmd is not None and np.all(r.q_out == sc.eq.q_star)  # only the inlet acts
    assert r.meta["upstream_delay_veh_s"] > 0 and r.meta["inlet_held_max_veh"] > 0


@pytest.mark.parametrize("name", ["vsl-backstepping", "two-sided-backstepping"])
def test_inlet_laws_on_the_nonlinear_plant(name):
    sc, r = _run(name, "nonlinear", T=300.0)
    assert r.rel_norm[-1] <= 1e-3


def test_inlet_limits_and_hold_time_apply():
    q = get_scenario("paper-nominal").eq.q_star
    sc, r = _run("two-sided-backstepping", "linear", T=60.0, q_in_min=0.97 * q, q_in_max=1.02 * q, inlet_hold=2.0,
                 dt=0.1)
    u = r.q_in_cmd
    assert u.min() >= 0.97 * q - 1e-12 and u.max() <= 1.02 * q + 1e-12
    assert np.isclose(u, 1.02 * q).any() or np.isclose(u, 0.97 * q).any()  # the limits bind at this amplitude
    changes = np.flatnonzero(np.diff(u) != 0) + 1
    assert np.all(np.diff(changes) >= 20)  # at most every 2 s at dt = 0.1 s
    with pytest.raises(ValueError, match="inlet limits"):
        get_scenario("paper-nominal").with_(q_in_min=2.0, q_in_max=1.0)


def test_result_saves_the_inlet_command(tmp_path):
    from cosim.simulate import Result

    sc, r = _run("vsl-backstepping", "linear", T=20.0)
    r.save(tmp_path / "run")
    back = Result.load(tmp_path / "run")
    np.testing.assert_array_equal(back.q_in_cmd, r.q_in_cmd)


def test_held_meter_keeps_the_outlet_command_at_q_star_or_above():
    """two-sided-held-meter: max(two-sided outlet law, q*), the same inlet law."""
    sc = get_scenario("paper-nominal", plant="linear").with_(T=60.0)
    free = simulate(sc, make_controller("two-sided-backstepping", sc))
    held = simulate(sc, make_controller("two-sided-held-meter", sc))
    q_star = sc.model.eq.q_star
    out_free, out_held = np.asarray(free.commands["outlet"]), np.asarray(held.commands["outlet"])
    assert (out_free < q_star - 1e-6).any() and (out_free > q_star + 1e-6).any()  # the law goes both ways
    assert out_held.min() >= q_star - 1e-12
    first = int(np.argmax(out_free < q_star - 1e-6))
    assert first > 0
    np.testing.assert_allclose(out_held[:first], out_free[:first], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(held.commands["inlet"])[:first], np.asarray(free.commands["inlet"])[:first],
                               rtol=1e-12)
