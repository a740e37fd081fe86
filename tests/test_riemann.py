"""The Riemann coordinates (models/riemann.py), the one implementation every law and measure uses."""

import numpy as np
import pytest

from cosim.scenarios import get_scenario
from models.linear import LinearPlant
from models.riemann import RiemannCoordinates


def test_round_trip_and_the_definitions():
    model = get_scenario("paper-nominal").model
    rc = RiemannCoordinates.of(model)
    eq = model.eq
    assert rc.a == pytest.approx(eq.rho_star + eq.v_star / eq.dV_star, rel=1e-15)
    assert rc.b == pytest.approx(-eq.v_star / eq.dV_star, rel=1e-15)
    rng = np.random.default_rng(0)
    x = np.linspace(0.0, model.L, 51)
    qd, vd = rng.normal(0.0, 0.05, 51), rng.normal(0.0, 1.0, 51)
    w, z = rc.to_wz(qd, vd, x)
    np.testing.assert_allclose(w, np.exp(x / (model.tau * eq.v_star)) * (qd - rc.a * vd), rtol=1e-14)
    q2, v2 = rc.from_wz(w, z, x)
    np.testing.assert_allclose(q2, qd, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(v2, vd, rtol=1e-12, atol=1e-15)


def test_the_linear_plant_state_is_the_riemann_map():
    model = get_scenario("paper-nominal").model
    plant = LinearPlant(model, nx=40)
    rc = RiemannCoordinates.of(model)
    qd = 0.01 * np.sin(plant.x / 50.0)
    vd = 0.5 * np.cos(plant.x / 70.0)
    st = plant.state_from_deviations(qd, vd)
    w, z = rc.to_wz(qd, vd, plant.x)
    np.testing.assert_allclose(st.w, w, rtol=1e-12)
    np.testing.assert_allclose(st.z, z, rtol=1e-15)


@pytest.mark.parametrize("field,value", [("rho_star", 0.0), ("v_star", -1.0), ("tau", np.inf), ("dV_star", 0.5)])
def test_refuses_a_degenerate_equilibrium(field, value):
    kw = dict(rho_star=0.1, v_star=10.0, dV_star=-50.0, tau=60.0)
    kw[field] = value
    with pytest.raises(ValueError, match=field):
        RiemannCoordinates(**kw)
