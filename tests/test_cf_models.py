"""calibration.cf_models (SUMO's IDM and W99 for one follower) against SUMO itself (cosim.sumo.replay)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.cf_models import MODELS, euler_leader, simulate_follower, vtype_attributes
from cosim.sumo.replay import replay_follower, replay_followers
from sumo_marks import needs_sumo

TOL = 1e-3  # m, the agreement asked of the reimplementation (measured: about 1e-12 m)

PARAMS = {
    "idm": [MODELS["idm"].theta(),
            MODELS["idm"].theta(accel=0.8, decel=1.5, tau=1.8, minGap=1.0, desiredSpeed=25.0),
            MODELS["idm"].theta(accel=2.8, decel=3.5, tau=0.6, minGap=4.0, desiredSpeed=33.0),
            MODELS["idm"].theta(accel=0.3, decel=0.5, tau=2.5, minGap=0.5, desiredSpeed=20.0)],
    "w99": [MODELS["w99"].theta(),
            MODELS["w99"].theta(minGap=1.5, cc1=0.9, cc2=4.0, cc3=-8.0, cc4=-0.35, cc6=11.44, cc8=3.5,
                                cc9=0.0, decel=3.0, desiredSpeed=30.0),
            MODELS["w99"].theta(minGap=5.0, cc1=2.2, cc2=9.5, cc3=-15.0, cc4=-0.1, cc5=0.1, cc6=2.0,
                                cc7=0.4, cc8=1.2, cc9=5.0, decel=2.0, desiredSpeed=22.0)],
}
STEPS = [(0.1, None), (0.1, 0.5), (0.5, None), (0.5, 1.0)]  # (step, action step)


def stop_and_go(step: float, T: float = 60.0):
    """15 m/s, braking at 1.5 m/s^2 to a stand (10 s), then 0.6 m/s^2 up to 12 m/s; 40 m ahead."""
    t = np.arange(0.0, T + 1e-9, step)
    v = np.interp(t, [0, 10, 20, 30, 50, 60], [15, 15, 0, 0, 12, 12])
    return euler_leader(140.0, v, step), v, 100.0, 15.0


def constant(step: float, T: float = 60.0):
    """20 m/s throughout, 60 m ahead of a follower at 14 m/s."""
    v = np.full(int(round(T / step)) + 1, 20.0)
    return euler_leader(160.0, v, step), v, 100.0, 14.0


def hard_restart(step: float, T: float = 40.0):
    """15 m/s down to 4 m/s at 3 m/s^2, then 2 m/s^2 up while the follower is still faster: the case
    where SUMO's W99 draws a random safe distance."""
    t = np.arange(0.0, T + 1e-9, step)
    v = np.interp(t, [0, 5, 8.67, 15, 40], [15, 15, 4, 16.7, 16.7])
    return euler_leader(130.0, v, step), v, 100.0, 15.0


LEADERS = {"stop_and_go": stop_and_go, "constant": constant}


# W99 with the second parameter set: SUMO 1.28 brakes where the W99 code read for this module does
# not. Stop-and-go, step 0.1: behind the standing leader W99 creeps on at 0.29 m/s (the "decelerate"
# branch returns 0 for a standing leader) and SUMO stops the follower dead 0.165 m behind it (where one
# more step would bring it under 0.1 minGap, SUMO's W99 collision distance), the reimplementation
# goes on (1.3 m apart after). Constant leader, step 0.5, action step 1.0: 9.3 m behind a leader
# 0.035 m/s faster SUMO brakes at its floor -10 + sqrt(v)/2 = -7.8 m/s^2, the reimplementation at
# -cc7 (11.5 m apart after). Both agree exactly until then.
KNOWN = {("w99", 1, "stop_and_go", 0.1, None), ("w99", 1, "constant", 0.5, 1.0)}


def _cases():
    metas, cases = [], []
    for model, thetas in PARAMS.items():
        for i, th in enumerate(thetas):
            for lead_name, lead in LEADERS.items():
                for step, act in STEPS:
                    lx, lv, x0, v0 = lead(step)
                    metas.append((model, i, lead_name, step, act))
                    cases.append(dict(model=model, theta=th, leader_x=lx, leader_v=lv, x0=x0, v0=v0,
                                      step=step, action_step=act))
    return metas, cases


@pytest.fixture(scope="module")
def replays():
    metas, cases = _cases()
    return metas, cases, replay_followers(cases)


def _ours(c):
    return simulate_follower(c["model"], c["theta"], c["leader_x"], c["leader_v"], c["x0"], c["v0"],
                             c["step"], action_step=c["action_step"])


@needs_sumo
@pytest.mark.slow
def test_agrees_with_sumo(replays):
    worst = {}
    for meta, c, r in zip(*replays):
        x, v = _ours(c)
        assert np.all(np.isfinite(r.x)) and r.x.shape == x.shape and r.collision is None
        dx, dv = np.max(np.abs(x - r.x)), np.max(np.abs(v - r.v))
        if meta in KNOWN:
            continue
        key = (c["model"], c["step"], c["action_step"])
        worst[key] = max(worst.get(key, 0.0), dx)
        assert dx < TOL and dv < TOL, (meta, dx, dv)
    print("\nmax |x - x_SUMO| (m) per (model, step, action step):",
          {k: f"{w:.1e}" for k, w in sorted(worst.items(), key=str)})


@needs_sumo
@pytest.mark.slow
def test_known_w99_disagreements(replays):
    """The KNOWN cases disagree, and agree exactly up to SUMO's extra braking."""
    for meta, c, r in zip(*replays):
        if meta not in KNOWN:
            continue
        x, _ = _ours(c)
        d = np.abs(x - r.x)
        k = int(np.argmax(d > 1e-9))
        print(f"\n{meta}: agree to {d[:k].max():.1e} m for k < {k}, then up to {d.max():.2f} m apart")
        assert d.max() > 1.0 and d[:k].max() < 1e-9 and np.all(np.diff(r.v[k - 1:k + 1]) < 0)


@needs_sumo
@pytest.mark.slow
def test_cases_exercise_braking_and_standing(replays):
    """The stop-and-go cases make the follower stand and brake hard, so the bounds are exercised."""
    _, cases, reps = replays
    stood = [r for c, r in zip(cases, reps) if c["leader_v"].min() == 0.0]
    assert all(r.v.min() < 0.5 for r in stood)
    assert any(np.min(np.diff(r.v)) / c["step"] < -2.0 for c, r in zip(cases, reps))


@needs_sumo
@pytest.mark.slow
def test_w99_random_safe_distance_case():
    """Leader slower than the follower and accelerating at >= 1 m/s^2: SUMO draws the safe distance,
    the reimplementation takes the draw's mean; the difference is measured, not zero."""
    step = 0.1
    lx, lv, x0, v0 = hard_restart(step)
    th = MODELS["w99"].theta()
    reps = replay_followers([dict(model="w99", theta=th, leader_x=lx, leader_v=lv, x0=x0, v0=v0,
                                  step=step)])
    x, _ = simulate_follower("w99", th, lx, lv, x0, v0, step)
    d = float(np.max(np.abs(x - reps[0].x)))
    print(f"\nW99 random safe-distance case: max |x - x_SUMO| = {d:.3f} m")
    assert 0.0 < d < 1.0  # measured 0.225 m


@needs_sumo
def test_replay_refuses_an_inconsistent_leader():
    lx, lv, x0, v0 = constant(0.5, T=5.0)
    with pytest.raises(ValueError, match="Euler-consistent"):
        replay_follower("idm", MODELS["idm"].theta(), lx + np.arange(lx.size) * 0.1, lv, x0, v0, 0.5)


def test_idm_equilibrium_gap():
    """Behind a constant-speed leader the IDM follower settles at s_e(v) = (s0 + v T)/sqrt(1 - (v/v0)^delta)."""
    th = MODELS["idm"].theta(accel=1.2, decel=2.0, tau=1.4, minGap=2.0, desiredSpeed=30.0)
    for step in (0.1, 0.5):
        lx, lv, x0, v0 = constant(step, T=600.0)
        x, v = simulate_follower("idm", th, lx, lv, x0, v0, step)
        s_e = (2.0 + 20.0 * 1.4) / np.sqrt(1 - (20.0 / 30.0) ** 4)
        assert abs((lx[-1] - 5.0 - x[-1]) - s_e) < 1e-3
        assert abs(v[-1] - 20.0) < 1e-6


def test_w99_cc9_has_no_effect():
    lx, lv, x0, v0 = stop_and_go(0.1)
    a = simulate_follower("w99", MODELS["w99"].theta(cc9=0.0), lx, lv, x0, v0, 0.1)[0]
    b = simulate_follower("w99", MODELS["w99"].theta(cc9=8.0), lx, lv, x0, v0, 0.1)[0]
    assert np.array_equal(a, b)


def test_interface():
    assert MODELS["idm"].params == ("accel", "decel", "tau", "minGap", "delta", "desiredSpeed")
    assert MODELS["w99"].params[0] == "minGap" and MODELS["w99"].params[1:10] == tuple(f"cc{i}" for i in range(1, 10))
    attrs = vtype_attributes("idm", MODELS["idm"].theta(), action_step=0.5)
    assert attrs["carFollowModel"] == "IDM" and attrs["maxSpeed"] == pytest.approx(200 / 3.6)
    assert attrs["actionStepLength"] == 0.5 and attrs["speedFactor"] == 1.0
    assert vtype_attributes("w99", MODELS["w99"].theta(cc8=3.0))["accel"] == 3.0
    lx, lv, x0, v0 = constant(0.1, T=10.0)
    x, v = simulate_follower("idm", MODELS["idm"].theta(), lx, lv, x0, v0, 0.1)
    assert x[0] == x0 and v[0] == v0 and x.shape == lx.shape
    out = (np.empty_like(lx), np.empty_like(lx))
    assert simulate_follower("idm", MODELS["idm"].theta(), lx, lv, x0, v0, 0.1, out=out)[0] is out[0]
    again, _ = simulate_follower("idm", MODELS["idm"].theta(), lx, lv, x[0], v[0], 0.1)
    assert np.array_equal(again, x)  # deterministic: the same start gives the same follower
    with pytest.raises(ValueError):
        simulate_follower("idm", np.ones(3), lx, lv, x0, v0, 0.1)
    with pytest.raises(ValueError):
        simulate_follower("gipps", np.ones(6), lx, lv, x0, v0, 0.1)
    with pytest.raises(ValueError):
        simulate_follower("idm", MODELS["idm"].theta(), lx, lv, x0, v0, 0.1, action_step=0.25)
