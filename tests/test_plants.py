"""Verification of the nonlinear and linearized plants (float64 throughout)."""

import numpy as np
import pytest

from models.arz import ARZPlant, CFLError, PlantBlowUp
from models.fd import DesignModel, Equilibrium, Greenshields, ThreeParameter
from models.linear import LinearPlant

PAPER = Greenshields(40.0, 0.16)
NGSIM = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
CASES = [(PAPER, 0.12), (NGSIM, 0.32)]


def _sinusoid(p, eq, amp=0.1):
    sn = np.sin(3 * np.pi * p.x / p.L)
    q, v = eq.q_star * (1 + amp * sn), eq.v_star * (1 - amp * sn)
    return p.state_from_fields(q / v, v)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("fd, rho", CASES)
def test_nonlinear_steady_state_preserved(fd, rho, backend):
    eq = Equilibrium(fd, rho)
    p = ARZPlant(fd, 60.0, 500.0, 64, eq.q_star, backend=backend)
    s = p.equilibrium_state(eq)
    dt = p.stable_dt(s)
    for _ in range(200):
        s = p.step(s, eq.q_star, dt)
    assert np.abs(s.rho - rho).max() <= 1e-14 * rho
    assert np.abs(s.y).max() <= 1e-14 * eq.q_star


def test_linear_steady_state_preserved():
    eq = Equilibrium(PAPER, 0.12)
    p = LinearPlant(DesignModel(eq, 60.0, 500.0), 64)
    s = p.equilibrium_state()
    for _ in range(200):
        s = p.step(s, eq.q_star, p.stable_dt())
    assert np.abs(s.w).max() == 0.0 and np.abs(s.z).max() == 0.0


@pytest.mark.parametrize("fd, rho", CASES)
def test_mass_conserved_with_boundary_fluxes(fd, rho):
    eq = Equilibrium(fd, rho)
    p = ARZPlant(fd, 60.0, 500.0, 100, eq.q_star)
    s = _sinusoid(p, eq)
    m0 = p.mass(s)
    out = inflow = 0.0
    rng = np.random.default_rng(0)
    for k in range(600):
        dt = 0.8 * p.stable_dt(s)
        s = p.step(s, eq.q_star * (1 + 0.1 * rng.standard_normal()), dt)
        out += s.q_out * dt
        inflow += eq.q_star * dt
    expected = m0 + inflow - out
    assert abs(p.mass(s) - expected) <= 1e-12 * m0


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_inlet_supply_queue_and_mass_balance_with_outlet_held_low(backend):
    """Outlet held at 0.9 q* for 900 s: the road jams up to rho_m, the inlet admits only what the
    jammed road takes, the rest queues outside the domain, and every vehicle is accounted for."""
    eq = Equilibrium(PAPER, 0.12)
    p = ARZPlant(PAPER, 60.0, 500.0, 100, eq.q_star, backend=backend)
    s = p.equilibrium_state(eq)
    m0, q_in, q_out, rho_max = p.mass(s), 0.0, 0.0, 0.0
    for _ in range(900):
        s = p.advance(s, 0.9 * eq.q_star, 1.0)
        q_in += s.q_in
        q_out += s.q_out
        rho_max = max(rho_max, s.rho.max())
    assert rho_max <= PAPER.rho_m * 1.01
    assert s.rho.max() >= 0.99 * PAPER.rho_m  # jammed at the inlet end
    assert s.q_in == pytest.approx(0.9 * eq.q_star, rel=1e-6)  # what the jammed road takes
    assert s.queue > 80.0  # the rest waits outside (about 0.12 veh/s x 900 s less what the road stored)
    assert abs(p.mass(s) - (m0 + q_in - q_out)) <= 1e-10 * m0  # road: admitted in - out
    assert abs(eq.q_star * 900.0 - q_in - s.queue) <= 1e-8 * q_in  # demand = admitted + queued


def test_inlet_queue_drains_when_supply_returns():
    """After 600 s at 0.9 q* the outlet opens to 1.05 q*: the queue enters at the first cell's
    equilibrium supply, numpy reference and compiled step alike."""
    eq = Equilibrium(PAPER, 0.12)
    ends = []
    for backend in ("numpy", "numba"):
        p = ARZPlant(PAPER, 60.0, 500.0, 100, eq.q_star, backend=backend)
        s = p.equilibrium_state(eq)
        for _ in range(600):
            s = p.advance(s, 0.9 * eq.q_star, 1.0)
        queued = s.queue
        assert queued > 50.0
        while s.t < 1800.0:
            s = p.step(s, 1.05 * eq.q_star, 0.5 * p.stable_dt(s))
        assert s.queue < 0.05 * queued
        ends.append((s.rho, s.queue))
    np.testing.assert_allclose(ends[0][0], ends[1][0], rtol=1e-9)
    assert ends[0][1] == pytest.approx(ends[1][1], rel=1e-6)


def test_density_above_jam_refused():
    eq = Equilibrium(PAPER, 0.12)
    p = ARZPlant(PAPER, 60.0, 500.0, 50, eq.q_star)
    with pytest.raises(PlantBlowUp, match="above the jam density rho_m = 160.0 veh/km"):
        p.state_from_fields(np.full(50, 0.17), np.full(50, 1.0))
    s = p.equilibrium_state(eq)
    with pytest.raises(PlantBlowUp, match="above the jam density"):  # an outlet wall: the model leaves its domain
        for _ in range(50):
            s = p.advance(s, 0.0, 0.2)


def test_outflow_saturation_is_reported_and_conservative():
    eq = Equilibrium(PAPER, 0.12)
    p = ARZPlant(PAPER, 60.0, 500.0, 50, eq.q_star)
    s = p.equilibrium_state(eq)
    s2 = p.step(s, 10.0, 0.2)  # far above the attainable flow
    assert s2.saturated and s2.q_out < 10.0
    assert s2.q_out == pytest.approx(PAPER.v_f * PAPER.rho_m / 4, rel=1e-12)  # Greenshields capacity at w = 0
    s3 = p.step(s, -1.0, 0.2)
    assert s3.saturated and s3.q_out == 0.0


def test_numba_and_numpy_steps_agree():
    for fd, rho in CASES:
        eq = Equilibrium(fd, rho)
        a = ARZPlant(fd, 60.0, 500.0, 80, eq.q_star, backend="numpy")
        b = ARZPlant(fd, 60.0, 500.0, 80, eq.q_star, backend="numba")
        sa, sb = _sinusoid(a, eq), _sinusoid(b, eq)
        dt = 0.9 * a.stable_dt(sa)
        for k in range(300):
            q = eq.q_star * (1 + 0.05 * np.sin(k / 20))
            sa, sb = a.step(sa, q, dt), b.step(sb, q, dt)
        assert np.allclose(sa.rho, sb.rho, rtol=1e-12, atol=0)
        assert np.allclose(sa.y, sb.y, rtol=1e-10, atol=1e-15)


def _smooth_run(nx, T=10.0):
    eq = Equilibrium(PAPER, 0.12)
    p = ARZPlant(PAPER, 60.0, 500.0, nx, eq.q_star)
    xe = np.linspace(0, 500.0, nx + 1)
    xq, wq = np.polynomial.legendre.leggauss(4)
    pts = xe[:-1, None] + (xe[1:] - xe[:-1])[:, None] * (xq[None, :] + 1) / 2
    bump = np.exp(-((pts - 250.0) / 60.0) ** 2)
    rho = (0.12 * (1 + 0.05 * bump) * wq / 2).sum(1)
    v = (10.0 * (1 - 0.05 * bump) * wq / 2).sum(1)
    s = p.state_from_fields(rho, v)
    n = int(np.ceil(T / (0.5 * p.dx / 30.0)))
    for _ in range(n):
        s = p.step(s, eq.q_star, T / n)
    return s.rho


@pytest.mark.slow
def test_nonlinear_scheme_second_order_on_smooth_problem():
    ref = _smooth_run(3200)
    errs = []
    for nx in (100, 200, 400):
        errs.append(np.abs(_smooth_run(nx) - ref.reshape(nx, -1).mean(1)).mean())
    slope = np.polyfit(np.log([100, 200, 400]), np.log(errs), 1)[0]
    assert -slope >= 1.8, (errs, slope)


def test_riemann_problem_shock_speed_matches_rankine_hugoniot():
    """A 1-shock (same Lagrangian marker on both sides, denser downstream) moves at [q]/[rho]."""
    fd = PAPER
    rL, rR = 0.10, 0.13
    w = 0.0  # equilibrium states on both sides: v = V(rho)
    vL, vR = fd.V(rL), fd.V(rR)
    qL, qR = rL * vL, rR * vR
    s_rh = (qR - qL) / (rR - rL)
    L, nx, x0, T = 1000.0, 800, 600.0, 12.0
    p = ARZPlant(fd, 1e9, L, nx, qL)  # no relaxation: homogeneous ARZ
    rho = np.where(p.x < x0, rL, rR)
    s = p.state_from_fields(rho, fd.V(rho) + w)
    n = int(np.ceil(T / (0.8 * p.dx / p.max_speed(s))))
    for _ in range(n):
        s = p.step(s, qR, T / n)
    # shock position: where the density crosses the middle value
    mid = 0.5 * (rL + rR)
    k = np.nonzero(s.rho >= mid)[0][0]
    xs = p.x[k - 1] + (mid - s.rho[k - 1]) / (s.rho[k] - s.rho[k - 1]) * p.dx
    assert xs == pytest.approx(x0 + s_rh * T, abs=2 * p.dx)
    assert abs(s_rh) > 1.0  # the test would notice a stationary front


def test_cfl_violation_refused():
    eq = Equilibrium(PAPER, 0.12)
    p = ARZPlant(PAPER, 60.0, 500.0, 100, eq.q_star)
    s = p.equilibrium_state(eq)
    with pytest.raises(CFLError, match="CFL violation"):
        p.step(s, eq.q_star, 10.0)
    lp = LinearPlant(DesignModel(eq, 60.0, 500.0), 100)
    with pytest.raises(CFLError, match="Courant number"):
        lp.step(lp.equilibrium_state(), eq.q_star, 1.0)
    # advance() substeps instead
    s2 = p.advance(s, eq.q_star, 10.0)
    assert s2.t == pytest.approx(10.0)


def test_blow_up_detected_with_clear_error():
    eq = Equilibrium(PAPER, 0.12)
    p = ARZPlant(PAPER, 60.0, 500.0, 50, eq.q_star)
    with pytest.raises(PlantBlowUp, match="admissible"):
        p.state_from_fields(np.full(50, -0.01), np.full(50, 10.0))
    s = p.equilibrium_state(eq)
    bad = type(s)(0.0, s.rho.copy(), s.y.copy())
    bad.rho[10] = np.nan
    with pytest.raises(PlantBlowUp, match="density nan veh/m in cell"):
        p.step(bad, eq.q_star, 0.1)


def test_bad_plant_parameters_refused():
    with pytest.raises(ValueError, match="tau must be positive"):
        ARZPlant(PAPER, -1.0, 500.0, 100, 1.2)
    with pytest.raises(ValueError, match="nx must be"):
        ARZPlant(PAPER, 60.0, 500.0, 2, 1.2)
    with pytest.raises(ValueError, match="backend"):
        ARZPlant(PAPER, 60.0, 500.0, 100, 1.2, backend="cuda")


def test_linear_plant_round_trips_fields():
    eq = Equilibrium(PAPER, 0.12)
    p = LinearPlant(DesignModel(eq, 60.0, 500.0), 50)
    rng = np.random.default_rng(1)
    qd, vd = 0.01 * rng.standard_normal(50), 0.1 * rng.standard_normal(50)
    s = p.state_from_deviations(qd, vd)
    rt, vt, qt = p.deviations(s)
    assert np.allclose(qt, qd, atol=1e-15) and np.allclose(vt, vd, atol=1e-15)
    assert np.allclose(qt, eq.rho_star * vt + eq.v_star * rt, atol=1e-15)


def test_advance_replans_when_the_speeds_grow_within_the_period():
    """A long period on a strongly perturbed state: speeds grow so far within dt that the substeps planned
    at its start would break the CFL limit (plain equal substeps raise); advance plans the rest anew, keeps
    every substep's Courant number <= cfl_max, ends at t + dt and conserves the vehicles."""
    fd = ThreeParameter.from_units(1079.27, 21.64, 0.15, 400.0)  # the SUMO default's design calibration
    eq = Equilibrium(fd, 0.15566)
    p = ARZPlant(fd, 60.0, 1000.0, 40, eq.q_star)
    s = _sinusoid(p, eq, amp=0.3)
    q, dt = 1.3, 120.0
    smax = p.max_speed(s)
    n = int(np.ceil(dt * smax / (0.9 * p.dx)))
    with pytest.raises(CFLError):  # the equal substeps planned at the start
        st = s
        for k in range(n):
            st = p._step(st, q, dt / n, smax if k == 0 else p.max_speed(st))
    courants = []
    real = p._step

    def spy(state, q_out, h, smax, q_in=None):
        courants.append(h * smax / p.dx)
        return real(state, q_out, h, smax, q_in)

    object.__setattr__(p, "_step", spy)
    s2 = p.advance(s, q, dt)
    assert s2.t == pytest.approx(s.t + dt, abs=1e-9) and len(courants) > n and max(courants) <= p.cfl_max
    expected = p.mass(s) + (s2.q_in - s2.q_out) * dt  # the period's mean boundary flows
    assert p.mass(s2) == pytest.approx(expected, rel=1e-12)
    # a period whose speeds stay within the plan: the planned equal substeps, as before
    courants.clear()
    p.advance(s, q, 30.0)
    assert len(courants) == int(np.ceil(30.0 * smax / (0.9 * p.dx)))
