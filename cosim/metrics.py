"""Measures of docs/theory.md section 6, each a function of a Result (and a reference Result for errors)."""

from __future__ import annotations

import numpy as np

from models.fd import fd_from_dict
from models.riemann import RiemannCoordinates

from .simulate import Result

REL_NORM_TIMES = (50.0, 75.0, 100.0, 150.0, 300.0)
# fuel model coefficients (docs/theory.md, section 6): b0 1/s, b1 1/m, b2 s^2/m^2, b3 s^3/m^2
FUEL_B = (2.5e-3, 2.45e-7, 1.25e-8, 9.5e-5)


def convergence_time(r: Result, threshold: float = 1e-2) -> float | None:
    """First time after which the relative norm stays below threshold (None if it never does)."""
    above = np.nonzero(r.rel_norm >= threshold)[0]
    if above.size == 0:
        return float(r.t[0])
    k = above[-1] + 1
    return float(r.t[k]) if k < r.t.size else None


def rel_norm_at(r: Result, times=REL_NORM_TIMES) -> dict:
    """Relative norm at the given times (s), linearly interpolated; times past the horizon are left out."""
    return {f"{t:g}": float(np.interp(t, r.t, r.rel_norm)) for t in times if t <= r.t[-1] + 1e-9}


def wz_norm(r: Result) -> np.ndarray:
    """||w||_L2 + ||z||_L2 over time, Riemann coordinates (docs/theory.md, section 2) from the fields."""
    sc = r.scenario
    rs, vs = sc["rho_star"], r.v_star
    rc = RiemannCoordinates(rs, vs, float(fd_from_dict(sc["fd"]).dV(rs)), sc["tau"])
    w, z = rc.to_wz(r.rho * r.v - rs * vs, r.v - vs, r.x)
    dx = _dx(r)
    return np.sqrt((w * w).sum(axis=1) * dx) + np.sqrt((z * z).sum(axis=1) * dx)


def _dx(r: Result) -> float:
    return float(r.x[1] - r.x[0])


def acceleration(r: Result) -> np.ndarray:
    """a = v_t + v v_x (m/s^2) by second-order finite differences."""
    v = r.v
    vt = np.gradient(v, r.t, axis=0)
    vx = np.gradient(v, r.x, axis=1)
    return vt + v * vx


def _integrate(f: np.ndarray, r: Result) -> float:
    return float(np.trapezoid(f.sum(axis=1) * _dx(r), r.t))


def traffic_indices(r: Result) -> dict:
    """Fuel (veh, model of docs/theory.md section 6), comfort ((m/s^2)^2 veh s... integrated) and total travel time (veh s)."""
    a = acceleration(r)
    at = np.gradient(a, r.t, axis=0)
    b0, b1, b2, b3 = FUEL_B
    fuel = np.maximum(0.0, b0 + b1 * r.v + b2 * r.v * a + b3 * a * a) * r.rho
    return {"fuel": _integrate(fuel, r), "comfort": _integrate((a * a + at * at) * r.rho, r),
            "ttt": _integrate(r.rho, r)}


def errors_vs(r: Result, ref: Result) -> dict:
    """MSE of (rho - rho_ref)/rho* and (v - v_ref)/v*, max/mean abs errors in veh/km and km/h."""
    if r.rho.shape != ref.rho.shape or not np.allclose(r.t, ref.t):
        raise ValueError(f"runs are on different grids: {r.rho.shape} vs {ref.rho.shape}; "
                         "compare runs of the same scenario, nx and control period")
    drho = r.rho - ref.rho
    dv = r.v - ref.v
    return {"mse_rho": float(np.mean((drho / r.rho_star) ** 2)), "mse_v": float(np.mean((dv / r.v_star) ** 2)),
            "max_abs_rho_veh_km": float(np.abs(drho).max() * 1e3), "mean_abs_rho_veh_km": float(np.abs(drho).mean() * 1e3),
            "max_abs_v_km_h": float(np.abs(dv).max() * 3.6), "mean_abs_v_km_h": float(np.abs(dv).mean() * 3.6)}


def indices_percent(r: Result, ref: Result) -> dict:
    a, b = traffic_indices(r), traffic_indices(ref)
    return {f"{k}_pct": 100.0 * a[k] / b[k] for k in a}


def summary(r: Result, t_F: float | None = None) -> dict:
    out = {"controller": r.controller, "convergence_time_s": convergence_time(r), "rel_norm_at": rel_norm_at(r),
           "rel_norm_final": float(r.rel_norm[-1]), "wall_s": r.timings["wall_s"], "steps": r.timings["steps"],
           "dt_s": r.timings["dt"], "per_step_controller_s": r.timings["per_step_controller_s"],
           "saturated_steps": r.meta.get("saturated_steps", 0)}
    wz = wz_norm(r)
    out["wz_norm_rel_final"] = float(wz[-1] / wz[0]) if wz[0] > 0 else 0.0
    if t_F is not None:
        out["t_F_s"] = t_F
    for key in ("inlet_queue_final_veh", "inlet_held_max_veh", "inlet_held_min_veh", "upstream_delay_veh_s"):
        if key in r.meta:
            out[key] = r.meta[key]
    if r.q_in_cmd is not None:
        out["q_in_cmd_range_veh_h"] = [float(np.nanmin(r.q_in_cmd)) * 3600, float(np.nanmax(r.q_in_cmd)) * 3600]
    return out
