"""SUMO's IDM and W99 car-following models for one follower behind a recorded leader (numba).

A reimplementation of how SUMO 1.28 moves a single-lane follower with ``carFollowModel="IDM"`` or
``"W99"`` and the default (semi-implicit Euler) update, so that a calibration can simulate a
follower thousands of times per leader-follower pair at microseconds each. ``cosim.sumo.replay``
runs SUMO itself on the same input; tests/test_cf_models.py checks that the two agree.

One simulation step of length dt (all vehicles decide on the state at the start of the step):

    gap    = (leader front - leader length) - follower front - minGap
    vPos   = the model's speed for the next step (below), from (v, gap, leader speed [, accelerations])
    vNext  = the bounds SUMO applies afterwards (MSCFModel::finalizeSpeed):
             vMin = min(max(v - b' dt, 0), max(vPos, max(v - emergencyDecel dt, 0)))
             vMax = max(vMin, min(v + (desiredSpeed - v) dt / actionStep, v + accel dt, desiredSpeed, vPos))
             vNext = vMax     (b' = max(decel, min(emergencyDecel, 1.5)) for IDM, decel for W99)
    x     += vNext dt        (position from the new speed: SUMO's default Euler update)

Speeds below 1e-4 dt m/s are set to 0 (SUMO's NUMERICAL_EPS_SPEED). With an action step (a multiple
of dt) the model and the bounds run only every action step, the first one in the first step;
in between the follower keeps its last acceleration (v += a dt, not below 0). Note: SUMO switches
to the ballistic update when a vType's actionStepLength exceeds the step, unless it is started with
``--step-method.ballistic false``; this module is the Euler update, so run SUMO with that option
(``cosim.sumo.replay`` does).

IDM (MSCFModel_IDM::_v), n = max(1, int(dt / 0.25 + 0.5)) sub-steps (idmStepping 0.25 s):

    repeat n times:  s* = minGap + max(0, v tau + v (v - vL) / (2 sqrt(accel decel)))
                     a  = accel (1 - (v / desiredSpeed)^delta - (s* / max(g, 0.001))^2)
                     v  = max(0, v + a dt / n);   g -= max(0, (v - vL) dt / n)
    with g = gap + minGap at the start; the free-road speed (the same with g = 1e6, vL = desiredSpeed,
    no minGap) is a second upper bound, as SUMO takes it for the end of the route.

W99 (MSCFModel_W99::followSpeed): Wiedemann's 1999 thresholds with dx = gap + minGap (CC0 is the
vType minGap, CC1 the headway, CC8 also SUMO's accel), dv = vL - v, aL the leader's and a the
follower's last acceleration:

    sdxc = cc0 + cc1 v (only while vL > 0)   sdxo = sdxc + cc2   sdxv = sdxo + cc3 (dv - cc4)
    sdv = cc6 dx^2 / 10^4   sdvc = cc4 - sdv (v > 0, else 0)   sdvo = sdv + cc5 (vL > cc5, else sdv)
    dv < sdvo, dx <= sdxc:  a = 0 if vL = 0, else min(aL + dv^2/(cc0 - dx) [dx > cc0, dv < 0]
                            or aL + (dv - sdvo)/2 [dx <= cc0, dv < 0] or 0, 0) limited to
                            [-10 + sqrt(v)/2, -cc7]
    dv < sdvc, dx < sdxv:   a = dv^2 / (2 (sdxc - dx - 0.1))
    dv < sdvo, dx < sdxo:   a = min(a, -cc7) if a <= 0 else max(a, cc7)
    else, dx > sdxc:        a = min(dv^2 / (sdxo - dx), cc8) if dx < sdxo else cc8   (otherwise 0)
    vPos = max(0, v + a dt)

SUMO draws two random numbers there: one enters the free acceleration limit cc8 + cc9 min(v, 80/3.6)
+ U(0,1) (always at least accel = cc8, which finalizeSpeed then imposes, so neither it nor cc9
changes the result: cc9 has no effect in SUMO), the other the safe distance when the leader is slower
and accelerates at 1 m/s^2 or more: sdxc = cc0 + cc1 (vL + dv (U - 0.5)). Here that draw is replaced
by its mean (sdxc = cc0 + cc1 vL): the one case where this module is not SUMO.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["CFModel", "MODELS", "simulate_follower", "vtype_attributes",
           "IDM_STEPPING", "euler_leader"]

IDM_STEPPING = 0.25  # SUMO's idmStepping default (s)
NUMERICAL_EPS = 0.001  # SUMO's NUMERICAL_EPS


@dataclass(frozen=True)
class CFModel:
    """A car-following model: its parameter vector's names (SUMO vType attributes; desiredSpeed is the
    vType maxSpeed with speedFactor 1 on a faster lane) and SUMO's defaults for a passenger car."""

    name: str
    params: tuple[str, ...]
    defaults: tuple[float, ...]
    sumo_name: str

    def theta(self, **kw) -> np.ndarray:
        """The defaults with some parameters replaced by name."""
        unknown = set(kw) - set(self.params)
        if unknown:
            raise ValueError(f"unknown {self.name} parameters: {sorted(unknown)}")
        return np.array([float(kw.get(p, d)) for p, d in zip(self.params, self.defaults)])


MODELS: dict[str, CFModel] = {
    "idm": CFModel("idm", ("accel", "decel", "tau", "minGap", "delta", "desiredSpeed"),
                   (2.6, 4.5, 1.0, 2.5, 4.0, 200 / 3.6), "IDM"),
    "w99": CFModel("w99", ("minGap", "cc1", "cc2", "cc3", "cc4", "cc5", "cc6", "cc7", "cc8", "cc9",
                           "decel", "desiredSpeed"),
                   (2.5, 1.3, 8.0, -12.0, -0.25, 0.35, 6.0, 0.25, 2.0, 1.5, 4.5, 200 / 3.6), "W99"),
}
_MODEL_ID = {"idm": 0, "w99": 1}


def _model(model: str) -> CFModel:
    try:
        return MODELS[model]
    except KeyError:
        raise ValueError(f"unknown car-following model {model!r}; known: {sorted(MODELS)}") from None


def _theta(model: str, theta) -> np.ndarray:
    m = _model(model)
    th = np.ascontiguousarray(theta, dtype=np.float64)
    if th.shape != (len(m.params),):
        raise ValueError(f"{model} needs {len(m.params)} parameters {m.params}, got shape {th.shape}")
    return th


def vtype_attributes(model: str, theta, *, emergency_decel: float = 9.0,
                     action_step: float | None = None) -> dict[str, float | str]:
    """The SUMO vType attributes that make SUMO drive theta (speedFactor 1, no speed deviation)."""
    m, th = _model(model), _theta(model, theta)
    attrs: dict[str, float | str] = {"carFollowModel": m.sumo_name}
    for name, value in zip(m.params, th):
        attrs["maxSpeed" if name == "desiredSpeed" else name] = float(value)
    if model == "w99":
        attrs["accel"] = float(th[m.params.index("cc8")])  # SUMO uses cc8 as accel anyway
    attrs.update(speedFactor=1.0, speedDev=0.0, emergencyDecel=float(emergency_decel))
    if action_step is not None:
        attrs["actionStepLength"] = float(action_step)
    return attrs


@njit(cache=True)
def _idm_speed(th, v, gap, v_lead, dt, iters, respect_min_gap):
    accel, decel, tau, min_gap, delta, v_des = th[0], th[1], th[2], th[3], th[4], th[5]
    two_sqrt_ab = 2.0 * math.sqrt(accel * decel)
    s0 = min_gap if respect_min_gap else 0.0
    g = gap + s0
    for _ in range(iters):
        s = max(0.0, v * tau + v * (v - v_lead) / two_sqrt_ab) + s0
        g = max(NUMERICAL_EPS, g)
        a = accel * (1.0 - (v / max(NUMERICAL_EPS, v_des)) ** delta - (s * s) / (g * g))
        v = max(0.0, v + (a * dt) / iters)
        g -= max(0.0, ((v - v_lead) * dt) / iters)
    return max(0.0, v)


@njit(cache=True)
def _w99_accel(th, v, gap, v_lead, a_lead, a_old):
    cc0, cc1, cc2, cc3, cc4, cc5, cc6, cc7, cc8 = th[0], th[1], th[2], th[3], th[4], th[5], th[6], th[7], th[8]
    dx = gap + cc0
    dv = v_lead - v
    sdxc = cc0
    if v_lead > 0:  # SUMO 1.28: no headway term behind a standing leader (v > 0 follows from dv < 0)
        v_slower = v if (dv >= 0 or a_lead < 1) else v_lead  # SUMO: v_lead + dv (U(0,1) - 0.5)
        sdxc += cc1 * max(0.0, v_slower)
    sdxo = sdxc + cc2
    sdxv = sdxo + cc3 * (dv - cc4)
    sdv = cc6 * dx * dx / 10000.0
    sdvc = cc4 - sdv if v > 0 else 0.0
    sdvo = sdv + cc5 if v_lead > cc5 else sdv
    if dv < sdvo and dx <= sdxc:  # decelerate, increase distance
        a = 0.0
        if v_lead > 0:
            if dv < 0:
                if dx > cc0:
                    a = min(a_lead + dv * dv / (cc0 - dx), 0.0)
                else:
                    a = min(a_lead + 0.5 * (dv - sdvo), 0.0)
            if a > -cc7:
                a = -cc7
            else:
                a = max(a, -10.0 + 0.5 * math.sqrt(v))
        return a
    if dv < sdvc and dx < sdxv:  # decelerate, decrease distance
        return 0.5 * dv * dv / (sdxc - dx - 0.1)
    if dv < sdvo and dx < sdxo:  # keep distance
        return min(a_old, -cc7) if a_old <= 0 else max(a_old, cc7)
    if dx > sdxc:  # accelerate up to cc8 (SUMO's larger random limit is cut to accel = cc8 later)
        return min(dv * dv / (sdxo - dx), cc8) if dx < sdxo else cc8
    return 0.0


@njit(cache=True)
def _finalize(model_id, th, v, v_pos, dt, action_step, emergency_decel):
    """MSCFModel::finalizeSpeed for a lone follower: deceleration and acceleration bounds."""
    if model_id == 0:
        accel, decel, v_des = th[0], th[1], th[5]
        comfortable = max(decel, min(emergency_decel, 1.5))
    else:
        accel, decel, v_des = th[8], th[10], th[11]
        comfortable = decel
    v_min_emergency = max(v - emergency_decel * dt, 0.0)
    v_min = min(max(v - comfortable * dt, 0.0), max(v_pos, v_min_emergency))
    a_max = (v_des - v) / action_step
    v_max = min(v + a_max * dt, min(min(v + accel * dt, v_des), v_pos))
    return max(v_min, v_max)


@njit(cache=True)
def _model_speed(model_id, th, v, gap, v_lead, a_lead, a_old, dt, iters):
    if model_id == 0:
        v_follow = _idm_speed(th, v, gap, v_lead, dt, iters, True)
        v_free = _idm_speed(th, v, 1e6, th[5], dt, iters, False)  # SUMO's bound for the route's end
        return min(v_follow, v_free)
    return max(0.0, v + _w99_accel(th, v, gap, v_lead, a_lead, a_old) * dt)


@njit(cache=True)
def _simulate(model_id, th, leader_x, leader_v, x0, v0, dt, leader_length, n_act, emergency_decel,
              tau_scale, out_x, out_v):
    n = leader_x.shape[0]
    th_k = th.copy() if tau_scale.shape[0] > 0 else th  # a copy only where the headway varies
    iters = max(1, int(dt / IDM_STEPPING + 0.5))
    action_step = n_act * dt
    eps_speed = 0.1 * NUMERICAL_EPS * dt
    min_gap = th[3] if model_id == 0 else th[0]
    x, v, a = x0, v0, 0.0
    out_x[0], out_v[0] = x, v
    for k in range(n - 1):
        if k % n_act == 0:
            gap = leader_x[k] - leader_length - x - min_gap
            a_lead = 0.0 if k == 0 else (leader_v[k] - leader_v[k - 1]) / dt
            if tau_scale.shape[0] > 0:  # the driver's headway at this step (IDM's tau, th[2])
                th_k[2] = th[2] * tau_scale[k]
            v_pos = _model_speed(model_id, th_k, v, gap, leader_v[k], a_lead, a, dt, iters)
            v_next = _finalize(model_id, th_k, v, v_pos, dt, action_step, emergency_decel)
        else:
            v_next = v + a * dt
        v_next = max(v_next, 0.0)
        if v_next < eps_speed:  # SUMO's NUMERICAL_EPS_SPEED
            v_next = 0.0
        a = (v_next - v) / dt
        v = v_next
        x += v * dt
        out_x[k + 1], out_v[k + 1] = x, v


def _action_steps(step: float, action_step: float | None) -> int:
    if action_step is None:
        return 1
    n = int(round(action_step / step))
    if n < 1 or abs(n * step - action_step) > 1e-9:
        raise ValueError(f"action_step {action_step} must be a positive multiple of step {step}")
    return n


def simulate_follower(model: str, theta: np.ndarray, leader_x: np.ndarray, leader_v: np.ndarray,
                      x0: float, v0: float, step: float, *, leader_length: float = 5.0,
                      action_step: float | None = None, emergency_decel: float = 9.0,
                      tau_scale: np.ndarray | None = None,
                      out: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """leader_x, leader_v: leader front position (m) and speed (m/s) at times k*step, k = 0..n-1.
    Returns the follower's front position and speed at the same times (x[0] = x0, v[0] = v0).

    theta: the parameters in ``MODELS[model].params`` order. action_step: SUMO's actionStepLength
    (a multiple of step; None: every step). out: two float64 arrays of length n to write into
    (no allocation). The leader acceleration W99 reads is (leader_v[k] - leader_v[k-1]) / step
    (0 at k = 0, as for a vehicle just inserted). tau_scale: IDM only, the driver's headway at step k is
    tau * tau_scale[k] (``calibration.cf_noise``: SUMO's setTau between steps); None: tau throughout."""
    th = _theta(model, theta)
    lx = np.ascontiguousarray(leader_x, dtype=np.float64)
    lv = np.ascontiguousarray(leader_v, dtype=np.float64)
    if lx.ndim != 1 or lx.shape != lv.shape or lx.size < 1:
        raise ValueError("leader_x and leader_v must be 1-D arrays of the same non-zero length")
    if not step > 0:
        raise ValueError("step must be > 0")
    n_act = _action_steps(step, action_step)
    if tau_scale is None:
        scale = np.empty(0)
    else:
        if model != "idm":
            raise ValueError(f"tau_scale: only IDM's headway varies, not {model}'s")
        scale = np.ascontiguousarray(tau_scale, dtype=np.float64)
        if scale.shape != lx.shape or not np.all(scale > 0):
            raise ValueError("tau_scale must be positive, one value per leader sample")
    if out is None:
        out = (np.empty(lx.size), np.empty(lx.size))
    _simulate(_MODEL_ID[model], th, lx, lv, float(x0), float(v0), float(step), float(leader_length),
              n_act, float(emergency_decel), scale, out[0], out[1])
    return out


def euler_leader(x0: float, v: np.ndarray, step: float) -> np.ndarray:
    """Leader positions that SUMO's Euler update realizes from the speeds v (x[k+1] = x[k] + v[k+1] step)."""
    v = np.asarray(v, dtype=float)
    x = np.empty_like(v)
    x[0] = x0
    for k in range(1, v.size):  # one addition a step, as SUMO adds them
        x[k] = x[k - 1] + v[k] * step
    return x
