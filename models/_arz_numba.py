"""Compiled MUSCL-Hancock step of the ARZ plant (numba). Same arithmetic as ARZPlant._step_numpy.

The fundamental diagram is passed as (kind, params): kind 0 = Greenshields (v_f, rho_m, gamma),
kind 1 = three-parameter (zeta, kappa, p, rho_m, a, b).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .fd import Greenshields, ThreeParameter


RHO_M_TOL = 1e-2  # densities more than 1 % above rho_m are inadmissible (overshoot at a jam front: 0.14 % measured)


@njit(cache=True, inline="always")
def _V(rho, kind, prm):
    if kind == 0:
        return prm[0] * (1.0 - (rho / prm[1]) ** prm[2])
    r = max(rho, 1e-12)
    d = r / prm[3] - prm[2]
    q = prm[0] * (prm[4] + (prm[5] - prm[4]) * r / prm[3] - math.sqrt(1.0 + prm[1] * prm[1] * d * d))
    return q / r


@njit(cache=True, inline="always")
def _dQ(rho, kind, prm):
    if kind == 0:
        g = prm[2]
        return prm[0] * (1.0 - (rho / prm[1]) ** g) - prm[0] * g * (rho / prm[1]) ** g
    d = rho / prm[3] - prm[2]
    return prm[0] / prm[3] * ((prm[5] - prm[4]) - prm[1] * prm[1] * d / math.sqrt(1.0 + prm[1] * prm[1] * d * d))


@njit(cache=True, inline="always")
def _dV(rho, kind, prm):
    if kind == 0:
        g = prm[2]
        return -prm[0] * g / prm[1] * (rho / prm[1]) ** (g - 1.0)
    r = max(rho, 1e-12)
    return (_dQ(r, kind, prm) * r - _V(r, kind, prm) * r) / (r * r)


@njit(cache=True)
def _slope(a, b):
    ab = a * b
    if ab > 0.0:
        return 2.0 * ab / (a + b)
    return 0.0


@njit(cache=True)
def eq_supply(v0, kind, prm):
    """Equilibrium (LWR) supply of a cell whose speed is v0: Q(rho_e) with V(rho_e) = v0 on the
    congested side, the capacity Q(rho_c) when rho_e lies on the free side. Bisections (V decreasing,
    Q concave on [0, rho_m])."""
    rho_m = prm[1] if kind == 0 else prm[3]
    a, b = 0.0, rho_m
    for _ in range(80):
        mid = 0.5 * (a + b)
        if _V(mid, kind, prm) > v0:
            a = mid
        else:
            b = mid
    rho_e = 0.5 * (a + b)
    if _dQ(rho_e, kind, prm) <= 0.0:
        return rho_e * _V(rho_e, kind, prm)
    a, b = 0.0, rho_m
    for _ in range(80):
        mid = 0.5 * (a + b)
        if _dQ(mid, kind, prm) > 0.0:
            a = mid
        else:
            b = mid
    rc = 0.5 * (a + b)
    return rc * _V(rc, kind, prm)


@njit(cache=True)
def step(rho, y, dt, dx, tau, q_in, queue_rate, kind, prm, out_rho, out_y, faces):
    """One step into out_rho, out_y. faces: work array (6, n). Returns (status, w_out, q_in_att).

    status 0: ok; 1: non-positive reconstructed density; 2: non-positive inlet speed.
    q_in is the inlet demand; the admitted inflow q_in_att = min(q_in, v0 rho_m) (the boundary
    density q/v0 cannot exceed the jam density; v0 the speed carried from the domain). queue_rate
    (veh/s, the queue outside divided by dt) adds to the demand up to the larger of that and the
    equilibrium supply of the first cell (eq_supply).
    The outlet flux is left to the caller (it needs the congested-branch solve): the caller
    passes it through out_rho[-1]/out_y[-1] updates via finish_outlet.
    """
    n = rho.shape[0]
    decay = math.exp(-0.5 * dt / tau)
    lam = dt / dx
    rl = faces[0]
    rr = faces[1]
    yl = faces[2]
    yr = faces[3]
    vl = faces[4]
    vr = faces[5]
    for i in range(n):
        yi = y[i] * decay
        if i == 0:
            sr = rho[1] - rho[0]
            sy = (y[1] - y[0]) * decay
        elif i == n - 1:
            sr = rho[n - 1] - rho[n - 2]
            sy = (y[n - 1] - y[n - 2]) * decay
        else:
            sr = _slope(rho[i] - rho[i - 1], rho[i + 1] - rho[i])
            sy = _slope((y[i] - y[i - 1]) * decay, (y[i + 1] - y[i]) * decay)
        a_l = rho[i] - 0.5 * sr
        a_r = rho[i] + 0.5 * sr
        b_l = yi - 0.5 * sy
        b_r = yi + 0.5 * sy
        if a_l <= 0.0 or a_r <= 0.0:
            return 1, 0.0, 0.0
        v_l = b_l / a_l + _V(a_l, kind, prm)
        v_r = b_r / a_r + _V(a_r, kind, prm)
        dfr = a_r * v_r - a_l * v_l
        dfy = b_r * v_r - b_l * v_l
        a_l -= 0.5 * lam * dfr
        a_r -= 0.5 * lam * dfr
        b_l -= 0.5 * lam * dfy
        b_r -= 0.5 * lam * dfy
        if a_l <= 0.0 or a_r <= 0.0:
            return 1, 0.0, 0.0
        rl[i] = a_l
        rr[i] = a_r
        yl[i] = b_l
        yr[i] = b_r
        vl[i] = b_l / a_l + _V(a_l, kind, prm)
        vr[i] = b_r / a_r + _V(a_r, kind, prm)
    v0 = vl[0]
    if v0 <= 0.0:
        return 2, 0.0, 0.0
    rho_m = prm[1] if kind == 0 else prm[3]
    q_adm = min(q_in, v0 * rho_m)
    if queue_rate > 0.0:
        q_adm = min(q_in + queue_rate, max(q_adm, eq_supply(v0, kind, prm)))
    rho_b = q_adm / v0
    f_r_prev = q_adm
    f_y_prev = q_adm * (v0 - _V(rho_b, kind, prm))
    for i in range(n - 1):
        rL = rr[i]
        yL = yr[i]
        vL = vr[i]
        rR = rl[i + 1]
        yR = yl[i + 1]
        vR = vl[i + 1]
        sL = min(vL + rL * _dV(rL, kind, prm), vR + rR * _dV(rR, kind, prm))
        sR = max(vL, vR)
        sL = min(sL, 0.0)
        sR = max(sR, 0.0)
        inv = 1.0 / (sR - sL)
        f_r = (sR * rL * vL - sL * rR * vR + sL * sR * (rR - rL)) * inv
        f_y = (sR * yL * vL - sL * yR * vR + sL * sR * (yR - yL)) * inv
        out_rho[i] = rho[i] - lam * (f_r - f_r_prev)
        out_y[i] = y[i] * decay - lam * (f_y - f_y_prev)
        f_r_prev = f_r
        f_y_prev = f_y
    # last cell: outlet flux added by the caller
    out_rho[n - 1] = rho[n - 1] + lam * f_r_prev
    out_y[n - 1] = y[n - 1] * decay + lam * f_y_prev
    return 0, yr[n - 1] / rr[n - 1], q_adm


def fd_code(fd) -> tuple[int, np.ndarray]:
    if isinstance(fd, Greenshields):
        return 0, np.array([fd.v_f, fd.rho_m, fd.gamma])
    if isinstance(fd, ThreeParameter):
        return 1, np.array([fd.zeta, fd.kappa, fd.p, fd.rho_m, fd._a, fd._b])
    raise TypeError(f"no compiled form for fundamental diagram {type(fd).__name__}")


@njit(cache=True)
def max_speed(rho, y, kind, prm):
    s = 0.0
    for i in range(rho.shape[0]):
        v = y[i] / rho[i] + _V(rho[i], kind, prm)
        lam = v + rho[i] * _dV(rho[i], kind, prm)
        s = max(s, abs(v), abs(lam))
    return s


@njit(cache=True)
def speed_and_max(rho, y, kind, prm, v):
    """The cells' speeds written into v (ARZPlant.measure's arithmetic) and, from the same speeds, the
    largest characteristic speed (max_speed's arithmetic: the same number)."""
    s = 0.0
    for i in range(rho.shape[0]):
        vi = y[i] / rho[i] + _V(rho[i], kind, prm)
        v[i] = vi
        lam = vi + rho[i] * _dV(rho[i], kind, prm)
        s = max(s, abs(vi), abs(lam))
    return s


@njit(cache=True)
def congested_density(w, q, kind, prm):
    """Compiled twin of models.fd.congested_density: (rho, q_attained) on the congested branch."""
    if kind == 0 and prm[2] == 1.0:
        a = prm[0] / prm[1]
        rho_peak = (w + prm[0]) / (2.0 * a)
        if rho_peak <= 0.0:
            return prm[1], 0.0
        g_peak = a * rho_peak * rho_peak
        if q >= g_peak:
            return rho_peak, g_peak
        qq = max(q, 0.0)
        disc = (w + prm[0]) ** 2 - 4.0 * a * qq
        return ((w + prm[0]) + math.sqrt(max(disc, 0.0))) / (2.0 * a), qq
    rho_m = prm[1] if kind == 0 else prm[3]
    lo = 1e-9 * rho_m
    if w + _dQ(lo, kind, prm) <= 0.0:
        rho_peak = lo
    else:
        a = lo
        b = 2.0 * rho_m
        while w + _dQ(b, kind, prm) > 0.0 and b < 64 * rho_m:
            b *= 2.0
        for _ in range(80):
            mid = 0.5 * (a + b)
            if w + _dQ(mid, kind, prm) > 0.0:
                a = mid
            else:
                b = mid
        rho_peak = 0.5 * (a + b)
    g_peak = rho_peak * w + rho_peak * _V(rho_peak, kind, prm)
    if q >= g_peak:
        return rho_peak, g_peak
    qq = max(q, 0.0)
    a = rho_peak
    b = max(rho_peak * 1.5, rho_m)
    while b * w + b * _V(b, kind, prm) > qq and b < 64 * rho_m:
        b *= 2.0
    fa = g_peak - qq
    fb = b * w + b * _V(b, kind, prm) - qq
    for _ in range(100):
        mid = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
        if not (a < mid < b):
            mid = 0.5 * (a + b)
        fm = mid * w + mid * _V(mid, kind, prm) - qq
        if abs(fm) <= 1e-15 * max(qq, 1e-12) or b - a < 1e-15 * rho_m:
            return mid, qq
        if fm > 0.0:
            a = mid
            fa = fm
        else:
            b = mid
            fb = fm
    return 0.5 * (a + b), qq


@njit(cache=True)
def full_step(rho, y, dt, dx, tau, q_in, queue_rate, q_out, kind, prm, work):
    """step + outlet flux + final relaxation half step.

    Returns (status, rho, y, q_attained, q_in_admitted); status 0 ok, 1 non-positive reconstructed
    density, 2 non-positive inlet speed, 3 inadmissible result (density not in (0, rho_m]).
    """
    n = rho.shape[0]
    out_rho = np.empty(n)
    out_y = np.empty(n)
    status, w_out, q_adm = step(rho, y, dt, dx, tau, q_in, queue_rate, kind, prm, out_rho, out_y, work)
    if status != 0:
        return status, out_rho, out_y, 0.0, 0.0
    _, q_att = congested_density(w_out, q_out, kind, prm)
    lam = dt / dx
    out_rho[n - 1] -= lam * q_att
    out_y[n - 1] -= lam * q_att * w_out
    decay = math.exp(-0.5 * dt / tau)
    rho_cap = (prm[1] if kind == 0 else prm[3]) * (1.0 + RHO_M_TOL)
    for i in range(n):
        out_y[i] *= decay
        if not (0.0 < out_rho[i] <= rho_cap):
            status = 3
    return status, out_rho, out_y, q_att, q_adm


@njit(cache=True)
def advance_period(rho, y, t, queue, q_in, dt, dx, tau, cfl, cfl_max, kind, prm, work, q, smax):
    """ARZPlant.advance of one period dt at outflow command q, compiled: the substeps planned from the
    largest characteristic speed at Courant number cfl, in the same arithmetic and order. Returns (status,
    rho, y, t, queue, q_out, q_in, saturated) after the period (q_out, q_in: the period's means, as
    ARZState); status 0, else the inputs as they were and 1-3 as full_step, 5 a substep whose Courant
    number would exceed cfl_max (Python's advance re-plans it, or raises the CFL error), 6 non-finite
    speeds: the caller redoes the period in Python, which re-plans or raises the plant's own error.
    smax: the state's largest characteristic speed when the caller has it (``speed_and_max``), else < 0."""
    if smax < 0.0:
        smax = max_speed(rho, y, kind, prm)
    n_sub = max(1, math.ceil(dt * smax / (cfl * dx))) if math.isfinite(smax) else 1
    h = dt / n_sub
    r0, y0, t0, queue0 = rho, y, t, queue
    mass_out = 0.0
    mass_in = 0.0
    q_last = 0.0
    adm_last = 0.0
    sat = False
    for j in range(n_sub):
        s = smax if j == 0 else max_speed(rho, y, kind, prm)
        courant = h * s / dx
        if not math.isfinite(courant):
            return 6, r0, y0, t0, queue0, 0.0, 0.0, False
        if courant > cfl_max:
            return 5, r0, y0, t0, queue0, 0.0, 0.0, False
        status, rho2, y2, q_att, q_adm = full_step(rho, y, h, dx, tau, q_in, queue / h, q, kind, prm, work)
        if status != 0:
            return status, r0, y0, t0, queue0, 0.0, 0.0, False
        sat = sat or abs(q_att - q) > 1e-12 * max(1.0, abs(q))
        rho, y = rho2, y2
        t = t + h
        queue = max(queue + (q_in - q_adm) * h, 0.0)
        mass_out += q_att * h
        mass_in += q_adm * h
        q_last = q_att
        adm_last = q_adm
    if n_sub > 1:
        return 0, rho, y, t, queue, mass_out / dt, mass_in / dt, sat
    return 0, rho, y, t, queue, q_last, adm_last, sat


@njit(cache=True)
def env_period(rho, y, t, queue, q, smax, k, cfg, kind, prm, work, boundary, bounds, obs, rec_t, rec_rho, rec_v, rec_q):
    """Period k of the ARZ environment (cosim.envs.core.ARZEnv): ``advance_period`` (cfg: q_in, dt, dx, tau,
    cfl, cfl_max, then rho*, v*), then the measured speed (ARZPlant.measure's arithmetic), the period
    recorded (rec_q[0, k], rec_q[1, k]: the command and the achieved outflow; rec_t, rec_rho, rec_v[k + 1]:
    the time and fields after it), the observation written into obs (models.rl.observe's float32
    arithmetic, clipped to [bounds[0], bounds[1]]) and the l2 reward's norms ||rho/rho* - 1||, ||v/v* - 1||.
    smax: as advance_period's. Returns advance_period's tuple, (norm rho, norm v) and the new state's
    largest characteristic speed (the next period's smax); nothing is written when its status is not 0.
    (The episode's constants travel in two arrays: a compiled call's cost grows with its arguments.)"""
    status, rho, y, t, queue, q_o, q_a, sat = advance_period(rho, y, t, queue, cfg[0], cfg[1], cfg[2], cfg[3], cfg[4],
                                                             cfg[5], kind, prm, work, q, smax)
    if status != 0:
        return status, rho, y, t, queue, q_o, q_a, sat, 0.0, 0.0, -1.0
    rho_s = cfg[6]
    v_s = cfg[7]
    low = bounds[0]
    high = bounds[1]
    nx = rho.shape[0]
    row = k + 1
    rec_q[0, k] = q
    rec_q[1, k] = q_o
    rec_t[row] = t
    v = rec_v[row]
    rec_rho[row] = rho
    smax = speed_and_max(rho, y, kind, prm, v)
    dr = 0.0
    dv = 0.0
    for i in range(nx):
        a = rho[i] / rho_s - 1.0
        b = v[i] / v_s - 1.0
        dr += a * a
        if b == b:  # an empty cell's NaN speed counts as the equilibrium
            dv += b * b
    n = 2 if boundary else nx
    one = np.float32(1.0)
    for j in range(n):
        i = (0 if j == 0 else nx - 1) if boundary else j
        o_r = np.float32(rho[i] / rho_s) - one
        o_v = np.float32(v[i] / v_s) - one
        obs[j] = 0.0 if o_r != o_r else min(max(o_r, low[j]), high[j])
        obs[n + j] = 0.0 if o_v != o_v else min(max(o_v, low[n + j]), high[n + j])
    return 0, rho, y, t, queue, q_o, q_a, sat, math.sqrt(dr), math.sqrt(dv), smax


@njit(cache=True)
def affine_loop(rho, y, t, queue, q_in, dt, n_steps, dx, tau, cfl, cfl_max, kind, prm, work,
                q0, g_rho, g_v, rho_ref, v_ref, q_min, q_max, t_rec, rho_rec, v_rec, q_cmd, q_out):
    """The closed loop of an affine state feedback q = q0 + g_rho . (rho - rho_ref) + g_v . (v - v_ref)
    (exact backstepping and every kernel controller), clipped to [q_min, q_max], on this plant, for
    n_steps control periods of dt: the same arithmetic, in the same order, as ARZPlant.measure +
    controller.command + ActuatorLimits.apply + ARZPlant.advance called from Python (tested bit for bit).

    Records t, rho, v before each step and the command and applied outflow of each step. Returns
    (k, status, rho, y, t, queue, limited): k the steps completed; status 0 when all were, else the
    step k stopped (1-3 as full_step, 4 a non-finite command, 5 a CFL violation, 6 non-finite speeds):
    the caller redoes step k in Python, which raises the plant's own error."""
    nx = rho.shape[0]
    v = np.empty(nx)
    dr = np.empty(nx)
    dv = np.empty(nx)
    limited = 0
    for k in range(n_steps):
        smax = speed_and_max(rho, y, kind, prm, v)
        t_rec[k] = t
        rho_rec[k] = rho
        v_rec[k] = v
        for i in range(nx):
            dr[i] = rho[i] - rho_ref
            dv[i] = v[i] - v_ref
        q_raw = q0 + (np.dot(g_rho, dr) + np.dot(g_v, dv))
        q = min(max(q_raw, q_min), q_max)
        if not math.isfinite(q):
            return k, 4, rho, y, t, queue, limited
        if q != q_raw:
            limited += 1
        status, rho2, y2, t2, queue2, q_o, _, _ = advance_period(rho, y, t, queue, q_in, dt, dx, tau, cfl, cfl_max,
                                                                 kind, prm, work, q, smax)
        if status != 0:
            return k, status, rho, y, t, queue, limited
        rho, y, t, queue = rho2, y2, t2, queue2
        q_cmd[k] = q
        q_out[k] = q_o
    return n_steps, 0, rho, y, t, queue, limited
