"""Gantries along the road (models/cascade.py): the cascade's convergence times against the theory
(docs/theory.md, section 7) on the linearized and the nonlinear plant, one gantry as the two-sided
design, and flow continuity at the gantries."""

import numpy as np
import pytest

from cosim.controllers import held_meter, make_controller
from cosim.loop import closed_loop
from cosim.scenarios import InitialCondition, get_scenario
from cosim.simulate import INLET_CFL, simulate
from models.cascade import Cascade, CascadeBackstepping, CascadePlant, cascade_times
from models.two_sided import convergence_times

THIRDS = (500.0 / 3, 1000.0 / 3)


def _conv(r, thr=1e-2):
    """The first time after which the relative norm stays below thr (as tests/test_two_sided.py)."""
    above = np.nonzero(r.rel_norm >= thr)[0]
    return r.t[above[-1] + 1]


def _run(scenario, gantries, plant="linear", nx=120, T=150.0, amplitude=None, dt=None, law="linear", held=False):
    sc = get_scenario(scenario, plant=plant).with_(T=T, nx=nx)
    if amplitude is not None:
        sc = sc.with_(ic=InitialCondition("stop-and-go", amplitude))
    layout = Cascade(sc.model, gantries)
    p = CascadePlant(layout, plant, nx, lambda x: sc.ic.deviations(sc.eq, sc.L, x))
    p.reset()
    if dt is None:
        dt = T / np.ceil(T / p.stable_dt(INLET_CFL))
    ctrl = CascadeBackstepping(layout, gantry_law=law)
    return layout, p, closed_loop(p, held_meter(ctrl, sc) if held else ctrl, T, dt)


def test_cascade_times_on_paper_nominal():
    m = get_scenario("paper-nominal").model  # L = 500 m, lambda1 = 10, lambda2 = 20 m/s
    assert cascade_times(Cascade(m))["cascade_s"] == pytest.approx(convergence_times(m)["two_sided_s"])
    # equal sub-segments l = L/n: max(l/lambda1, l/lambda2) + (n - 1) l/lambda2
    for n, t in ((2, 25.0 + 12.5), (3, 50.0 / 3 + 2 * 25.0 / 3), (10, 5.0 + 9 * 2.5)):
        th = cascade_times(Cascade.equal(m, n))
        assert th["cascade_s"] == pytest.approx(t) and th["bound_s"] == pytest.approx(50.0 / n)
    # unequal: z leaves the 200 m segment after 10 s, w the 300 m one after 30 s, then 15 s across it
    assert cascade_times(Cascade(m, (300.0,)))["cascade_s"] == pytest.approx(45.0)
    # lambda1 > lambda2: the speed wave crosses every segment, the gantries do not shorten L/lambda2
    d = get_scenario("demand-high").model
    assert cascade_times(Cascade.equal(d, 3))["cascade_s"] == pytest.approx(d.L / d.lambda2)


def test_one_gantry_is_the_two_sided_design():
    sc = get_scenario("paper-nominal", plant="linear").with_(T=100.0)
    ref = simulate(sc, make_controller("two-sided-backstepping", sc))
    _, _, r = _run("paper-nominal", (), nx=sc.nx, T=sc.T, dt=ref.timings["dt"])
    np.testing.assert_allclose(r.rel_norm, ref.rel_norm, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(r.commands["inlet"], ref.commands["inlet"], rtol=1e-12)


@pytest.mark.parametrize("scenario, gantries, nx", [
    ("paper-nominal", (), 120), ("paper-nominal", (250.0,), 120), ("paper-nominal", THIRDS, 120),
    ("paper-nominal", (300.0,), 120),
    ("demand-high", (), 480), ("demand-high", (250.0,), 480), ("demand-high", THIRDS, 480)])
def test_linear_cascade_reaches_the_theory_time(scenario, gantries, nx):
    layout, _, r = _run(scenario, gantries, nx=nx, T=300.0 if scenario == "demand-high" else 150.0)
    t_th = cascade_times(layout)["cascade_s"]
    assert abs(_conv(r) - t_th) <= 0.1 * t_th, (_conv(r), t_th)
    assert r.rel_norm[-1] < 1e-4


@pytest.mark.parametrize("gantries", [(), (250.0,), THIRDS, (300.0,)])
@pytest.mark.parametrize("amplitude", [0.02, 0.1])
def test_nonlinear_cascade_reaches_the_theory_time(gantries, amplitude):
    """The gantries' equilibrium law; measured 49.0 / 37.6 / 33.0 / 45.0 s at 2 %, 50.6 / 38.5 / 32.1 / 45.6 s
    at 10 % (the default stop-and-go)."""
    layout, p, r = _run("paper-nominal", gantries, plant="nonlinear", amplitude=amplitude, law="equilibrium")
    t_th = cascade_times(layout)["cascade_s"]
    assert abs(_conv(r) - t_th) <= 0.1 * t_th, (_conv(r), t_th)
    assert max(p.queues()) == 0.0


def test_linearized_gantry_law_leaves_a_second_order_residual():
    """On the nonlinear plant the linear law q* + r z lets a marker of second order through each gantry;
    at 2 % amplitude with three sub-segments the norm stays above 1e-2 long after the theory time."""
    layout, _, r = _run("paper-nominal", THIRDS, plant="nonlinear", amplitude=0.02)
    t_th = cascade_times(layout)["cascade_s"]
    assert _conv(r) > 1.3 * t_th, (_conv(r), t_th)  # measured 54.1 s against 33.3 s


def test_flow_continuity_at_the_gantries():
    """Vehicles on the road change only by what the inlet lets in and the meter lets out."""
    layout, p, r = _run("paper-nominal", THIRDS, plant="nonlinear", T=60.0)
    dx = p.dx
    mass = r.rho.sum(axis=1) * dx
    net = float(np.sum(r.commands["inlet"] - r.q_out) * r.timings["dt"]) - sum(p.queues())
    assert mass[-1] - mass[0] == pytest.approx(net, abs=1e-9 * mass[0])
    assert abs(mass[-1] - mass[0]) > 1.0  # the loop moved vehicles: the balance is not trivially zero
    assert set(r.commands) == {"inlet", "gantry1", "gantry2", "outlet"}


def test_layout_and_grid_are_checked():
    m = get_scenario("paper-nominal").model
    with pytest.raises(ValueError, match="increase strictly"):
        Cascade(m, (300.0, 200.0))
    with pytest.raises(ValueError, match="whole number"):
        CascadePlant(Cascade(m, (251.0,)), "linear", 100)


def test_held_meter_never_lets_the_outlet_command_fall_below_q_star():
    """cascade-held-meter: the same gantry commands; the outlet command max(two-sided law, q*)."""
    *_, free = _run("paper-nominal", THIRDS, T=60.0, amplitude=0.1)
    layout, _, held = _run("paper-nominal", THIRDS, T=60.0, amplitude=0.1, held=True)
    q_star = layout.model.eq.q_star
    out_free, out_held = np.asarray(free.commands["outlet"]), np.asarray(held.commands["outlet"])
    assert (out_free < q_star - 1e-6).any() and (out_free > q_star + 1e-6).any()  # the law goes both ways
    assert out_held.min() >= q_star - 1e-12
    first = int(np.argmax(out_free < q_star - 1e-6))  # identical up to the first command the floor changes
    assert first > 0
    np.testing.assert_allclose(out_held[:first], out_free[:first], rtol=1e-12)
    sc = get_scenario("paper-nominal", plant="linear")
    assert make_controller("cascade-held-meter", sc, gantries=THIRDS).limits.q_min == q_star
