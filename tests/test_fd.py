import math

import numpy as np
import pytest

from models.fd import (DesignModel, Equilibrium, Greenshields, ThreeParameter, congested_density,
                       fd_from_dict)


def test_paper_nominal_equilibrium():
    eq = Equilibrium(Greenshields(40.0, 0.16), 0.12)
    assert eq.v_star == pytest.approx(10.0)
    assert eq.q_star == pytest.approx(1.2)
    assert eq.lambda1 == pytest.approx(10.0)
    assert eq.lambda2 == pytest.approx(20.0)
    m = DesignModel(eq, 60.0, 500.0)
    assert m.t_F == pytest.approx(75.0)
    assert m.kappa_L == pytest.approx(math.exp(-500 / 600))


@pytest.mark.parametrize("rho, v_kmh, q_vh, l1, l2", [
    (0.100, 20.25, 2025.0, 5.625, 3.75), (0.110, 16.875, 1856.25, 4.6875, 5.625), (0.120, 13.5, 1620.0, 3.75, 7.5)])
def test_demand_equilibria_match_spec(rho, v_kmh, q_vh, l1, l2):
    eq = Equilibrium(Greenshields(15.0, 0.16), rho)
    assert eq.v_star * 3.6 == pytest.approx(v_kmh)
    assert eq.q_star * 3600 == pytest.approx(q_vh)
    assert (eq.lambda1, eq.lambda2) == pytest.approx((l1, l2))


def test_three_parameter_ngsim_values():
    fd = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
    eq = Equilibrium(fd, 0.32)
    assert eq.v_star * 3.6 == pytest.approx(22.6, abs=0.5)
    assert eq.q_star * 3600 == pytest.approx(7140, rel=0.02)
    assert eq.lambda1 == pytest.approx(6.2, abs=0.1)
    assert eq.lambda2 == pytest.approx(3.5, abs=0.1)
    # derivatives against finite differences, critical density where Q' = 0
    r = np.linspace(0.05, 0.75, 15)
    h = 1e-7
    assert np.allclose(fd.dQ(r), (fd.Q(r + h) - fd.Q(r - h)) / (2 * h), rtol=1e-6, atol=1e-9)
    assert np.allclose(fd.dV(r), (fd.V(r + h) - fd.V(r - h)) / (2 * h), rtol=1e-5, atol=1e-6)
    assert abs(fd.dQ(fd.rho_c)) < 1e-12
    assert fd.Q(0.0) == pytest.approx(0.0, abs=1e-15) and fd.Q(fd.rho_m) == pytest.approx(0.0, abs=1e-12)


def test_greenshields_derivatives_and_critical_density():
    fd = Greenshields(30.0, 0.2, 1.7)
    r = np.linspace(0.01, 0.19, 10)
    h = 1e-7
    assert np.allclose(fd.dV(r), (fd.V(r + h) - fd.V(r - h)) / (2 * h), rtol=1e-6)
    assert abs(fd.dQ(fd.rho_c)) < 1e-12


@pytest.mark.parametrize("fd, rho", [(Greenshields(40.0, 0.16), 0.12),
                                     (ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0), 0.32)])
def test_equilibrium_from_demand_round_trip(fd, rho):
    eq = Equilibrium(fd, rho)
    assert Equilibrium.from_demand(fd, eq.q_star).rho_star == pytest.approx(rho, rel=1e-10)


def test_congested_density_inverts_and_saturates():
    fd = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
    w = 0.3
    rho, q = congested_density(fd, w, 1.5)
    assert q == 1.5 and rho * (w + fd.V(rho)) == pytest.approx(1.5, rel=1e-12)
    assert w + fd.dQ(rho) < 0  # congested branch
    rho_s, q_s = congested_density(fd, w, 100.0)  # not attainable: saturated at the maximum
    assert q_s < 100.0 and abs(w + fd.dQ(rho_s)) < 1e-6
    g = Greenshields(40.0, 0.16)
    rho_g, q_g = congested_density(g, 0.0, 1.2)
    assert (rho_g, q_g) == pytest.approx((0.12, 1.2))


def test_refuses_free_flow_and_infeasible_equilibria():
    g = Greenshields(40.0, 0.16)
    with pytest.raises(ValueError, match="free flow"):
        Equilibrium(g, 0.05)
    with pytest.raises(ValueError, match="infeasible"):
        Equilibrium(g, 0.2)
    with pytest.raises(ValueError, match="exceeds the capacity"):
        Equilibrium.from_demand(g, 10.0)


@pytest.mark.parametrize("make", [lambda: Greenshields(-1.0, 0.16), lambda: Greenshields(40.0, 0.0),
                                  lambda: Greenshields(40.0, 0.16, gamma=float("nan")),
                                  lambda: ThreeParameter(0.3, -2.0, 0.3, 0.8), lambda: ThreeParameter(0.3, 2.0, 1.3, 0.8),
                                  lambda: DesignModel(Equilibrium(Greenshields(40.0, 0.16), 0.12), 0.0, 500.0),
                                  lambda: DesignModel(Equilibrium(Greenshields(40.0, 0.16), 0.12), 60.0, -5.0)])
def test_refuses_non_positive_parameters(make):
    with pytest.raises(ValueError, match="must"):
        make()


def test_fd_dict_round_trip_and_unknown_kind():
    for fd in (Greenshields(40.0, 0.16, 1.3), ThreeParameter(0.37, 16.5, 0.28, 0.8)):
        assert fd_from_dict(fd.to_dict()) == fd
    with pytest.raises(ValueError, match="unknown fundamental diagram"):
        fd_from_dict({"kind": "daganzo"})
