"""SPECIALIST (models/specialist.py) on synthetic waves: a jam moving upstream at -18 km/h is detected and
the zones upstream of its tail show the limit; no jam, no limit; a jam whose outflow the limited state
cannot undercut is left alone."""

import math

import numpy as np
import pytest

from models.measurement import Measurement
from models.specialist import KMH, Specialist, SpecialistParams, detect_jam, plan_for, shock

GANTRIES = (250.0, 500.0, 750.0)
DX = 25.0
X = (np.arange(40) + 0.5) * DX
# states (rho veh/m pooled over 4 lanes, v m/s): inflow 50 veh/km at 90 km/h, jam 300 veh/km, outflow 70 veh/km
# at 70 km/h; the jam speed makes the head move at -18 km/h: w23 = (q3 - q2) / (rho3 - rho2)
RHO1, V1, RHO3, V3, RHO2 = 0.05, 90 * KMH, 0.07, 70 * KMH, 0.30
Q3 = RHO3 * V3
Q2 = Q3 + (-18 * KMH) * (RHO2 - RHO3)


@pytest.fixture(scope="module")
def model():
    from cosim.study.sumo_compare import design_scenario

    return design_scenario(None, "sumo-ngsim-i80-gantries").model


def wave(t: float, tail0: float = 775.0, length: float = 100.0, q3: float = Q3, c: float = -18 * KMH) -> Measurement:
    """The jam [tail, tail + length] moving at c (m/s) from tail0 at t = 0, free flow around it."""
    tail = tail0 + c * t
    jam = (X > tail) & (X < tail + length)
    down = X >= tail + length
    rho = np.where(jam, RHO2, np.where(down, RHO3, RHO1))
    q = np.where(jam, Q2, np.where(down, q3, RHO1 * V1))
    return Measurement(t, X, rho, q / rho, q, float(RHO1 * V1))


def test_the_jam_and_its_states_are_measured(model):
    sp = Specialist(model, GANTRIES)
    jam = detect_jam(wave(0.0), sp.params, sp.rho_jam)
    assert jam.x_tail == pytest.approx(775.0) and jam.x_head == pytest.approx(875.0)
    assert jam.s2 == pytest.approx((RHO2, Q2)) and jam.s3 == pytest.approx((RHO3, Q3))
    assert jam.s1 == pytest.approx((RHO1, RHO1 * V1))
    assert shock(jam.s2, jam.s3, 0.0) == pytest.approx(-18 * KMH)  # the head's speed from the states


def test_a_moving_jam_activates_the_zones_upstream_of_its_tail_at_the_limit(model):
    sp = Specialist(model, GANTRIES)
    off = sp.command(0.0, wave(0.0, tail0=925.0, length=100.0))  # head at the segment end: not assessed
    assert set(off) == {"outlet", "inlet_limit", "gantry1_limit", "gantry2_limit", "gantry3_limit"}
    assert all(v == pytest.approx(100 * KMH) for k, v in off.items() if k != "outlet")
    cmd = sp.command(30.0, wave(0.0))
    p = sp.plan
    assert p is not None and sp.activations == 1
    # the limited state undercuts the outflow, the jam shrinks, and the area reaches D upstream of the tail
    assert p.s4[1] < 0.95 * Q3 and p.w42 > p.w23 == pytest.approx(-18 * KMH)
    assert p.t_dissolve == pytest.approx(100.0 / (p.w42 - p.w23))
    assert p.x_up <= 775.0 - p.extent
    assert {k for k, v in cmd.items() if k != "outlet" and v == pytest.approx(60 * KMH)} == \
        {f"{z}_limit" for z in p.zones}
    assert "gantry3" in p.zones and cmd["outlet"] == pytest.approx(model.eq.q_star)
    # the jam moves on at -18 km/h: the limits stay for min_duration, then lift once it has dissolved
    assert sp.command(60.0, wave(30.0))["gantry3_limit"] == pytest.approx(60 * KMH)
    free = Measurement(300.0, X, np.full(40, RHO1), np.full(40, V1), np.full(40, RHO1 * V1), RHO1 * V1)
    late = sp.command(300.0, free)
    assert sp.plan is None and all(v == pytest.approx(100 * KMH) for k, v in late.items() if k != "outlet")


def test_no_jam_no_limits(model):
    sp = Specialist(model, GANTRIES)
    free = Measurement(0.0, X, np.full(40, RHO1), np.full(40, V1), np.full(40, RHO1 * V1), RHO1 * V1)
    slow_light = Measurement(0.0, X, np.full(40, 0.03), np.full(40, 20 * KMH), np.full(40, 0.03 * 20 * KMH), 0.1)
    for m in (free, slow_light):  # free flow; slow but light traffic (below the jam density) is no jam
        assert detect_jam(m, sp.params, sp.rho_jam) is None
        cmd = sp.command(0.0, m)
        assert sp.plan is None and all(v == pytest.approx(100 * KMH) for k, v in cmd.items() if k != "outlet")


def test_an_unresolvable_jam_is_left_alone(model):
    sp = Specialist(model, GANTRIES)
    # outflow 2700 veh/h: the limited state (50 veh/km x 60 km/h = 3000 veh/h) does not undercut it
    m = wave(0.0, q3=0.75)
    jam = detect_jam(m, sp.params, sp.rho_jam)
    assert jam is not None and plan_for(jam, sp.model, sp.params, sp.zones) is None
    sp.command(0.0, m)
    assert sp.plan is None and sp.activations == 0
    # a jam too long for the zones: resolvable in principle, but the area would have to reach beyond x = -250 m
    long = wave(0.0, tail0=500.0, length=300.0)
    assert plan_for(detect_jam(long, sp.params, sp.rho_jam), sp.model, sp.params, sp.zones) is None


def test_tuning_is_checked():
    for kw in ({"v_limit": 20 * KMH}, {"margin": 1.0}, {"min_duration": 1000.0}, {"rho_jam": -1.0},
               {"v_jam": math.nan}):
        with pytest.raises(ValueError, match="SPECIALIST"):
            SpecialistParams(**kw)


def test_the_tuning_for_a_congested_design_model_makes_the_limited_area_pass_less_than_q_star(model):
    """for_model: jam below min(35 km/h, 0.7 v*), the largest limit up to 60 km/h whose congested-branch
    flow is at most (1 - margin) q* (so that a jam discharging about q* can dissolve)."""
    from models.cascade import equilibrium_density

    p = SpecialistParams.for_model(model)
    eq = model.eq
    assert p.v_jam == pytest.approx(min(35 * KMH, 0.7 * eq.v_star))
    target = (1 - p.margin) * eq.q_star
    flow = lambda v: equilibrium_density(eq.fd, v) * v  # noqa: E731
    assert p.v_jam < p.v_limit < 60 * KMH
    assert flow(p.v_limit) <= target < flow(p.v_limit + 0.5 * KMH)
    # on that road a jam discharging q* is resolvable with the scaled limit, not with the published 60 km/h
    rho2 = 1.3 * eq.rho_star
    s = {"s1": (eq.rho_star, eq.q_star), "s2": (rho2, 0.6 * eq.q_star), "s3": (0.95 * eq.rho_star, eq.q_star)}
    from models.specialist import Jam  # noqa: PLC0415

    jam = Jam(800.0, 900.0, 32, 36, **s)
    sp = Specialist(model, GANTRIES)
    assert plan_for(jam, model, p, sp.zones) is not None and plan_for(jam, model, SpecialistParams(), sp.zones) is None


def test_fixed_limits_hold_every_zone_at_its_limit_and_the_meter_at_its_rate():
    from cosim.controllers import make_controller
    from cosim.scenarios import get_scenario

    sc = get_scenario("paper-nominal")
    c = make_controller("fixed-limits", sc, gantries=(250.0, 500.0))
    assert c.actuators == ("outlet", "inlet_limit", "gantry1_limit", "gantry2_limit")
    for t in (0.0, 300.0):
        cmd = c.command(t, None)
        assert cmd == {"outlet": sc.model.eq.q_star, "inlet_limit": 50 / 3.6, "gantry1_limit": 50 / 3.6,
                       "gantry2_limit": 50 / 3.6}
