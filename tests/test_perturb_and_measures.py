"""Perturbation wrappers, the inflow pulse, the traffic measures on hand-computed cases, and further
checks of the linearized plant (order, mass balance, agreement with the nonlinear plant)."""

import numpy as np
import pytest

from cosim import metrics
from cosim.controllers import make_controller
from cosim.scenarios import InitialCondition, get_scenario
from cosim.simulate import Result, simulate
from models.measurement import Measurement
from models.perturb import Quantized, SensorPerturbation


class Recorder:
    """A controller that remembers what it saw and commands a fixed value."""

    name = "recorder"

    def __init__(self, q=1.0):
        self.q, self.seen = q, []

    def command(self, t, m):
        self.seen.append(m)
        return self.q

    def reset(self):
        self.seen = []


def _meas(t, n=4, rho=0.1, v=10.0):
    x = np.arange(n) * 10.0
    return Measurement(t, x, np.full(n, rho), np.full(n, v), np.full(n, rho * v), 1.0)


def test_sensor_delay_is_a_zero_order_hold_of_the_history():
    rec = Recorder()
    p = SensorPerturbation(rec, delay=2.5)
    for k in range(8):
        p.command(float(k), _meas(float(k)))
    # at t the controller sees the newest sample at least 2.5 s old, or the oldest one before that
    assert [m.t for m in rec.seen] == [0.0, 0.0, 0.0, 0.0, 1.0, 2.0, 3.0, 4.0]
    p.reset()
    assert rec.seen == []
    p.command(10.0, _meas(10.0))
    assert rec.seen[0].t == 10.0  # history cleared by reset


def test_sensor_noise_is_seeded_relative_and_consistent():
    def seen(seed, n=20000):
        rec = Recorder()
        p = SensorPerturbation(rec, noise=0.02, seed=seed)
        p.command(0.0, _meas(0.0, n=n))
        p.command(1.0, _meas(1.0, n=n))
        return rec.seen

    a, b, c = seen(3), seen(3), seen(4)
    for ma, mb in zip(a, b):
        np.testing.assert_array_equal(ma.rho, mb.rho)  # same seed, same numbers
    assert not np.array_equal(a[0].rho, c[0].rho)
    assert not np.array_equal(a[0].rho, a[1].rho)  # a new draw every period
    rel = a[0].rho / 0.1 - 1.0
    assert abs(rel.mean()) < 5 * 0.02 / np.sqrt(rel.size) and rel.std() == pytest.approx(0.02, rel=0.03)
    np.testing.assert_allclose(a[0].q, a[0].rho * a[0].v)  # q recomputed from the perturbed fields
    rec = Recorder()
    SensorPerturbation(rec, noise=0.0).command(0.0, m := _meas(0.0))
    assert rec.seen[0] is m  # no noise: untouched


def test_quantized_command_hand_values():
    for q, step, want in ((1.234, 0.1, 1.2), (1.26, 0.1, 1.3), (0.75, 0.5, 1.0), (0.74, 0.5, 0.5), (-0.26, 0.5, -0.5)):
        assert Quantized(Recorder(q), step).command(0.0, _meas(0.0)) == pytest.approx(want, abs=1e-12)
    with pytest.raises(ValueError, match="quantization step"):
        Quantized(Recorder(), 0.0)
    with pytest.raises(ValueError, match="sensor delay"):
        SensorPerturbation(Recorder(), delay=-1.0)


def test_inflow_pulse_reaches_the_plant_for_its_duration():
    sc = get_scenario("paper-nominal").with_(T=60.0, dt=0.5, inflow_pulse=(0.2, 10.0, 20.0))
    rec = Recorder(sc.eq.q_star)
    simulate(sc, rec)
    t = 0.5 * np.arange(len(rec.seen))  # period k starts at k dt (the plant clock may round)
    np.testing.assert_allclose([m.t for m in rec.seen], t, atol=1e-9)
    q_in = np.array([m.q_in for m in rec.seen])
    inside = (t >= 10.0) & (t < 30.0)
    np.testing.assert_allclose(q_in[inside], 1.2 * sc.eq.q_star)
    np.testing.assert_allclose(q_in[~inside], sc.eq.q_star)


def _result(t, rho, v, L=500.0):
    nx = rho.shape[1]
    x = (np.arange(nx) + 0.5) * L / nx
    n = t.size - 1
    return Result({}, "hand", t, x, rho, v, np.zeros(n), np.zeros(n), np.ones(t.size))


def test_fuel_comfort_ttt_hand_computed():
    b0, b1, b2, b3 = metrics.FUEL_B
    t = np.linspace(0.0, 100.0, 101)
    rho = np.full((101, 50), 0.1)
    # constant state: no acceleration
    r = _result(t, rho, np.full((101, 50), 10.0))
    ind = metrics.traffic_indices(r)
    assert ind["ttt"] == pytest.approx(0.1 * 500 * 100, rel=1e-12)  # veh s
    assert ind["fuel"] == pytest.approx((b0 + b1 * 10.0) * 0.1 * 500 * 100, rel=1e-12)
    assert ind["comfort"] == pytest.approx(0.0, abs=1e-20)
    # uniform acceleration a = 0.1 m/s^2: v = 10 + 0.1 t, the integrand is linear in t (trapezoid exact)
    v = np.repeat((10.0 + 0.1 * t)[:, None], 50, axis=1)
    ind = metrics.traffic_indices(_result(t, rho, v))
    int_v = 10.0 * 100 + 0.05 * 100**2  # integral of v dt
    assert ind["fuel"] == pytest.approx(0.1 * 500 * (b0 * 100 + b1 * int_v + b2 * 0.1 * int_v + b3 * 0.01 * 100),
                                        rel=1e-12)
    assert ind["comfort"] == pytest.approx(0.01 * 0.1 * 500 * 100, rel=1e-9)  # a^2 rho L T, a_t = 0
    assert ind["ttt"] == pytest.approx(5000.0, rel=1e-12)


def _linear_run(nx, T=40.0, ic="low-frequency", amp=0.05, ctl="open-loop", plant="linear"):
    sc = get_scenario("paper-nominal", plant=plant, nx=nx).with_(T=T, ic=InitialCondition(ic, amp), dt=T / 400)
    return sc, simulate(sc, make_controller(ctl, sc))


def test_linear_plant_second_order_self_convergence():
    prev, diffs = None, []
    for nx in (50, 100, 200, 400):
        rho = _linear_run(nx)[1].rho[-1]
        if prev is not None:
            diffs.append(np.abs(rho.reshape(-1, 2).mean(axis=1) - prev).mean())
        prev = rho
    orders = np.log2(np.array(diffs[:-1]) / np.array(diffs[1:]))
    assert orders[-1] >= 1.6, orders  # measured 1.36 then 1.83


def test_linear_plant_mass_balance_converges():
    errs = []
    for nx in (50, 400):
        sc, r = _linear_run(nx, ctl="backstepping")
        m = (r.rho - sc.rho_star).sum(axis=1) * (sc.L / nx)
        out = np.sum((r.q_out - sc.eq.q_star) * np.diff(r.t))  # inflow stays q*
        errs.append(abs(m[-1] - m[0] + out))
        assert abs(m[-1] - m[0]) > 1.0  # vehicles do leave: the balance is not trivially 0
    assert errs[1] < errs[0] / 5 and errs[1] < 1e-5 * sc.L * sc.rho_star


def test_linear_and_nonlinear_agree_at_small_amplitude():
    ratios = []
    for amp in (1e-2, 5e-3):
        _, rl = _linear_run(200, T=60.0, ic="stop-and-go", amp=amp, ctl="backstepping")
        sc, rn = _linear_run(200, T=60.0, ic="stop-and-go", amp=amp, ctl="backstepping", plant="nonlinear")
        ratios.append(np.abs(rn.rho - rl.rho).max() / np.abs(rn.rho - sc.rho_star).max())
    assert ratios[0] < 0.05 and ratios[1] < 0.6 * ratios[0], ratios  # measured 0.039, 0.018
