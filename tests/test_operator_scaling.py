"""Operators trained at L = 500 m serve other road lengths through the exact scale invariance."""

import numpy as np
import pytest

from models.fd import DesignModel, Equilibrium, Greenshields
from models.kernels import numerical_kernels

torch = pytest.importorskip("torch")


def test_scale_invariance_of_the_kernels_is_exact():
    eq = Equilibrium(Greenshields(40.0, 0.16), 0.12)
    s = np.linspace(0, 1000, 41)
    a = numerical_kernels(DesignModel(eq, 60.0, 1000.0), 100).at_outlet(s)
    b = numerical_kernels(DesignModel(eq, 30.0, 500.0), 100).at_outlet(s / 2)
    assert np.allclose(a[0], b[0] / 2, rtol=1e-12) and np.allclose(a[1], b[1] / 2, rtol=1e-12)


def test_no_kernels_on_a_1000_m_road_match_the_solver():
    from cosim.controllers import controller_names, make_controller
    from cosim.scenarios import Scenario

    if "no-kernels" not in controller_names():
        pytest.skip("no shipped no-kernels weights")
    fd = Greenshields(40.0, 0.16)
    sc = Scenario("long", fd, 0.12, tau=60.0, L=1000.0)  # tau L0/L = 30 s lies in the training box
    c = make_controller("no-kernels", sc)
    s = (np.arange(40) + 0.5) * 25.0
    kw, kv = c._outlet(s)
    ew, ev = numerical_kernels(sc.model, 200).at_outlet(s)
    assert np.abs(kw - ew).max() < 5e-3 * np.abs(ew).max()
    assert np.abs(kv - ev).max() < 5e-3 * np.abs(ev).max()
    with pytest.raises(ValueError, match="box"):
        make_controller("no-kernels", sc.with_(tau=300.0))  # tau L0/L = 150 s: outside [20, 120] s


def test_feedback_operator_on_a_1000_m_road_follows_exact_backstepping():
    # the state-feedback law at L = 1000 m through the scaling tau -> tau L0 / L, in closed loop on the
    # nonlinear plant against exact backstepping on the same road
    from cosim.controllers import controller_names, make_controller
    from cosim.scenarios import Scenario
    from cosim.simulate import simulate

    if "no-control-feedback" not in controller_names():
        pytest.skip("no shipped no-control-feedback weights")
    fd = Greenshields(40.0, 0.16)
    sc = Scenario("long", fd, 0.12, tau=60.0, L=1000.0, T=400.0)
    exact = simulate(sc, make_controller("backstepping", sc))
    op = simulate(sc, make_controller("no-control-feedback", sc))
    ref = np.abs(exact.rho[0] - sc.eq.rho_star).max()
    assert np.abs(op.rho[-1] - sc.eq.rho_star).max() < 0.05 * ref  # stabilized
    assert np.abs(op.rho - exact.rho).max() < 0.1 * ref
    with pytest.raises(ValueError, match="box"):
        make_controller("no-control-feedback", sc.with_(tau=300.0))  # tau L0/L = 150 s: outside the box
