"""One entry point for a PDE closed loop: simulate(scenario, controller) -> Result."""

from __future__ import annotations

import collections
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models.arz import ARZPlant, ARZState
from models.arz import _nb  # the compiled step (None without numba)
from models.control import ActuatorLimits, Controller
from models.linear import LinearPlant
from models.measurement import Measurement

from .scenarios import Scenario


def make_plant(sc: Scenario):
    if sc.plant == "nonlinear":
        return ARZPlant(sc.fd, sc.tau, sc.L, sc.nx, sc.eq.q_star)
    return LinearPlant(sc.model, sc.nx)


def initial_state(sc: Scenario, plant):
    rho, v, q_lin = sc.ic.deviations(sc.eq, sc.L, plant.x)
    if sc.plant == "nonlinear":
        return plant.state_from_fields(rho, v)
    return plant.state_from_deviations(q_lin, v - sc.eq.v_star)


INLET_CFL = 0.4  # default control period of controllers that command the inlet, as a fraction of the CFL limit


def control_period(sc: Scenario, plant, state, cfl: float = 0.9) -> float:
    """The scenario's dt, or `cfl` of the CFL limit of the initial state, so that T/dt is an integer.

    Controllers that command the inlet get INLET_CFL by default: the inlet law cancels the reflection
    w(0) = -r z(0) + U0 only as well as its held command follows z(0); at 0.9 of the CFL limit the
    linearized two-sided loop reaches 1e-2 at 59 s instead of 49 s (theory 50 s, paper nominal)."""
    if sc.dt is not None:
        return sc.dt
    dt = plant.stable_dt(state, cfl)
    return sc.T / math.ceil(sc.T / dt)


@dataclass(frozen=True)
class Result:
    """A closed-loop run. Arrays: t (n+1,), x (nx,), rho, v (n+1, nx) in veh/m and m/s, q_cmd and
    q_out (n,) commanded and applied outflow (veh/s) on [t_k, t_k+1), rel_norm (n+1,)."""

    scenario: dict
    controller: str
    t: np.ndarray
    x: np.ndarray
    rho: np.ndarray
    v: np.ndarray
    q_cmd: np.ndarray
    q_out: np.ndarray
    rel_norm: np.ndarray
    timings: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    q_in_cmd: np.ndarray | None = None  # commanded inflow (veh/s) on [t_k, t_k+1) when an inlet actuator acts

    @property
    def rho_star(self) -> float:
        return self.scenario["rho_star"]

    @property
    def v_star(self) -> float:
        return self.scenario["model"]["equilibrium"]["v_star"]

    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write <path>.npz (arrays) and <path>.json (metadata)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        npz = path.with_suffix(".npz")
        extra = {} if self.q_in_cmd is None else {"q_in_cmd": self.q_in_cmd}
        np.savez_compressed(npz, t=self.t, x=self.x, rho=self.rho, v=self.v, q_cmd=self.q_cmd,
                            q_out=self.q_out, rel_norm=self.rel_norm, **extra)
        js = path.with_suffix(".json")
        js.write_text(json.dumps({"format_version": 1, "scenario": self.scenario, "controller": self.controller,
                                  "timings": self.timings, "meta": self.meta}, indent=2))
        return npz, js

    @classmethod
    def load(cls, path: str | Path) -> "Result":
        path = Path(path)
        d = json.loads(path.with_suffix(".json").read_text())
        with np.load(path.with_suffix(".npz")) as a:
            arrays = {k: a[k] for k in a.files}
        return cls(d["scenario"], d["controller"], timings=d["timings"], meta=d["meta"], **arrays)


def relative_norm(rho: np.ndarray, v: np.ndarray, rho_star: float, v_star: float, dx: float) -> np.ndarray:
    """||(rho~/rho*, v~/v*)||_L2(t) / ||.||_L2(0) for fields of shape (n_t, nx)."""
    n = np.sqrt((((rho - rho_star) / rho_star) ** 2 + ((v - v_star) / v_star) ** 2).sum(axis=1) * dx)
    return n / n[0] if n[0] > 0 else n


def inlet_cost(q_in: np.ndarray, dt: float, q_star: float) -> dict:
    """What an inlet actuator holds back: with arrivals at q*, the vehicles held upstream
    H(t) = int (q* - q_in) dt (negative: more let in than arrived), its maximum (veh) and the upstream
    delay int max(H, 0) dt (veh s). Empty when no inlet command was given."""
    if np.isnan(q_in).all():
        return {}
    held = np.cumsum((q_star - np.nan_to_num(q_in, nan=q_star)) * dt)
    return {"inlet_held_max_veh": float(max(held.max(), 0.0)), "inlet_held_min_veh": float(min(held.min(), 0.0)),
            "upstream_delay_veh_s": float(np.sum(np.maximum(held, 0.0)) * dt)}


MAX_RECORD_BYTES = 4 * 2**30  # the recorded rho, v fields of one run


def check_allocation(n_steps: int, nx: int, record_every: int = 1) -> None:
    """Refuse, before allocating, a run whose recorded fields would not fit (MAX_RECORD_BYTES)."""
    need = 2 * 8 * (n_steps // record_every + 1) * nx
    if need > MAX_RECORD_BYTES:
        raise ValueError(f"the run would record {n_steps} steps x {nx} cells = {need / 2**30:.1f} GiB of fields "
                         f"(limit {MAX_RECORD_BYTES / 2**30:.0f} GiB): shorten --T, use fewer cells (--nx) or a "
                         "longer control period (--dt)")


class SensingWindow:
    """The measurement a controller sees with a sensing window: Edie's definitions over the last k
    control periods, i.e. density and flow averaged over the last k plant measurements (the current
    one included; fewer at the start), speed = flow / density (Edie's TTD / TTS; the last speed
    where the density is 0), inflow averaged. k = 1 passes the plant's measurement unchanged."""

    def __init__(self, k: int):
        if k < 1:
            raise ValueError(f"sensing window must hold at least one control period, got {k}")
        self.k = int(k)
        self._recent: collections.deque = collections.deque(maxlen=self.k)

    def __call__(self, m: Measurement) -> Measurement:
        if self.k == 1:
            return m
        self._recent.append(m)
        rho = np.mean([r.rho for r in self._recent], axis=0)
        q = np.mean([r.q for r in self._recent], axis=0)
        v = np.divide(q, rho, out=np.array(m.v, dtype=float), where=rho > 0)
        return Measurement(m.t, m.x, rho, v, q, float(np.mean([r.q_in for r in self._recent])))


def _fused_loop(plant, state, controller, dt: float, n: int, limits: ActuatorLimits, t_rec, rho_rec, v_rec,
                q_cmd, q_out):
    """The loop compiled in one call (``models._arz_numba.affine_loop``) where the plant is the compiled ARZ
    plant and the controller an affine state feedback (``affine_law``: exact backstepping, the kernel
    operators, the open loop); the same numbers as the Python loop, bit for bit (tests/test_simulate_fused.py).
    Returns (steps done, state, limited steps, controller seconds). The controller's cost is then
    measured apart: its own command() timed on the last measurement, times the steps.
    Steps not done (a plant error at step k) are left to the Python loop, which raises the plant's error."""
    law = getattr(controller, "affine_law", None)
    if law is None or not isinstance(plant, ARZPlant) or plant._compiled is None or n == 0:
        return 0, state, 0, 0.0
    a = law(plant.x)
    if a is None:
        return 0, state, 0, 0.0
    q0, g_rho, g_v, rho_ref, v_ref = a
    k, status, rho, y, t, queue, limited = _nb.affine_loop(
        state.rho, state.y, state.t, state.queue, plant.q_in, dt, n, plant.dx, plant.tau, 0.9, plant.cfl_max,
        *plant._compiled, plant._work, float(q0), np.ascontiguousarray(g_rho, dtype=float),
        np.ascontiguousarray(g_v, dtype=float), float(rho_ref), float(v_ref), float(limits.q_min),
        float(limits.q_max), t_rec, rho_rec, v_rec, q_cmd, q_out)
    if k > 0:
        state = ARZState(t, rho, y, float(q_out[k - 1]), False, plant.q_in, queue)
    if k == 0:
        return 0, state, 0, 0.0
    m = plant.measure(state)
    reps = min(k, 50)
    c0 = time.perf_counter()
    for _ in range(reps):
        controller.command(m.t, m)
    return k, state, int(limited), (time.perf_counter() - c0) / reps * k


def simulate(sc: Scenario, controller: Controller, record_every: int = 1, sensing_window: float | None = None,
             compiled: bool = True) -> Result:
    """Run the closed loop of scenario sc with the controller: every control period, measure the
    plant, command an outflow (clipped to the scenario's actuator limits), advance the plant.

    sensing_window: None (default): the controller sees the plant's state at the control instant;
    a window (s): it sees the measurement averaged over the last round(window / dt) control periods
    (``SensingWindow``, Edie's definitions as in the SUMO plant's sensing). The recorded fields are
    the plant's own in both cases.
    compiled: run the compiled loop where it applies (``_fused_loop``); False keeps the Python loop for
    every step (the same numbers: for tests and the benchmark's comparison)."""
    plant = make_plant(sc)
    state = initial_state(sc, plant)
    inlet = "inlet" in getattr(controller, "actuators", ())
    dt = control_period(sc, plant, state, INLET_CFL if inlet else 0.9)
    n = int(round(sc.T / dt))
    check_allocation(n, sc.nx, record_every)
    sense = None
    if sensing_window is not None:
        if not (math.isfinite(sensing_window) and sensing_window > 0):
            raise ValueError(f"sensing window must be positive (s), got {sensing_window!r}")
        sense = SensingWindow(max(1, int(round(sensing_window / dt))))
    limits = ActuatorLimits(sc.q_min, sc.q_max)
    controller.reset()
    nrec = n // record_every + 1
    t_rec = np.empty(nrec)
    rho_rec = np.empty((nrec, sc.nx))
    v_rec = np.empty((nrec, sc.nx))
    q_cmd = np.empty(n)
    q_out = np.empty(n)
    ctrl_s = 0.0
    limited = 0
    eq = sc.eq
    q_in_k, t_in_change = None, -math.inf  # inlet command held for sc.inlet_hold s
    q_in_rec = np.full(n, np.nan)
    advance = plant.advance
    t0 = time.perf_counter()
    pulse = None
    if sc.inflow_pulse is not None:
        size, start, dur = sc.inflow_pulse
        pulse = (start, start + dur, plant.with_inflow(sc.eq.q_star * (1.0 + size)), plant)
    k0 = 0
    if compiled and pulse is None and sense is None and record_every == 1 and not inlet:
        k0, state, limited, ctrl_s = _fused_loop(plant, state, controller, dt, n, limits, t_rec, rho_rec, v_rec,
                                                 q_cmd, q_out)
    for k in range(k0, n):
        if pulse is not None:
            plant = pulse[2] if pulse[0] <= k * dt < pulse[1] else pulse[3]
            advance = plant.advance
        m = plant.measure(state)
        if k % record_every == 0:
            r = k // record_every
            t_rec[r] = m.t
            rho_rec[r] = m.rho
            v_rec[r] = m.v
        if sense is not None:
            m = sense(m)
        c0 = time.perf_counter()
        q_raw = controller.command(m.t, m)
        if isinstance(q_raw, dict):  # named actuators (models.two_sided.ACTUATORS)
            q_in_raw = q_raw.get("inlet")
            q_raw = q_raw.get("outlet", eq.q_star)
            if q_in_raw is not None and (q_in_k is None or k * dt >= t_in_change + sc.inlet_hold - 1e-9):
                q_in_k = min(max(float(q_in_raw), sc.q_in_min), sc.q_in_max)
                t_in_change = k * dt
        q = limits.apply(q_raw)
        ctrl_s += time.perf_counter() - c0
        limited += q != q_raw
        q_cmd[k] = q
        if q_in_k is None:
            state = advance(state, q, dt)
        else:
            state = advance(state, q, dt, q_in=q_in_k)
            q_in_rec[k] = q_in_k
        q_out[k] = state.q_out
    wall = time.perf_counter() - t0
    m = plant.measure(state)
    if n % record_every == 0:
        t_rec[-1], rho_rec[-1], v_rec[-1] = m.t, m.rho, m.v
    else:
        t_rec, rho_rec, v_rec = t_rec[:-1], rho_rec[:-1], v_rec[:-1]
    rel = relative_norm(rho_rec, v_rec, eq.rho_star, eq.v_star, plant.dx)
    return Result(sc.to_dict(), getattr(controller, "name", type(controller).__name__), t_rec, plant.x.copy(),
                  rho_rec, v_rec, q_cmd, q_out, rel,
                  timings={"wall_s": wall, "controller_s": ctrl_s, "steps": n, "dt": dt,
                           "per_step_controller_s": ctrl_s / max(n, 1), "compiled_steps": k0},
                  meta={"record_every": record_every,
                        **({"sensing_window_periods": sense.k} if sense is not None else {}),
                        # commands the actuator limits changed, plus those the plant could not attain
                        "saturated_steps": int(limited) + int(np.sum(np.abs(q_out - q_cmd) > 1e-9 * max(1.0, eq.q_star))),
                        "limited_steps": int(limited),
                        "inlet_queue_final_veh": float(getattr(state, "queue", 0.0)),
                        **inlet_cost(q_in_rec, dt, eq.q_star)},
                  q_in_cmd=None if np.isnan(q_in_rec).all() else q_in_rec)
