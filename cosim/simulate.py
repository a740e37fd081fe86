"""The PDE plants in the one closed loop: ``PDEPlant`` (the ``cosim.loop.Plant`` protocol around
``ARZPlant`` / ``LinearPlant`` and their state) and ``simulate(scenario, controller) -> Result``, which
builds it and runs ``cosim.loop.closed_loop`` (also ``simulate(plant, controller, horizon, period)`` for
any plant)."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping

import numpy as np

from models.arz import ARZPlant, ARZState
from models.arz import _nb  # the compiled step (None without numba)
from models.control import ActuatorLimits, Controller
from models.linear import LinearPlant
from models.measurement import Measurement

from .loop import (MAX_RECORD_BYTES, InflowPulse, Plant, Result, SensingWindow, check_allocation,  # noqa: F401
                   closed_loop, relative_norm)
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


def inlet_cost(q_in: np.ndarray, dt: float, q_star: float) -> dict:
    """What an inlet actuator holds back: with arrivals at q*, the vehicles held upstream
    H(t) = int (q* - q_in) dt (negative: more let in than arrived), its maximum (veh) and the upstream
    delay int max(H, 0) dt (veh s). Empty when no inlet command was given."""
    if np.isnan(q_in).all():
        return {}
    held = np.cumsum((q_star - np.nan_to_num(q_in, nan=q_star)) * dt)
    return {"inlet_held_max_veh": float(max(held.max(), 0.0)), "inlet_held_min_veh": float(min(held.min(), 0.0)),
            "upstream_delay_veh_s": float(np.sum(np.maximum(held, 0.0)) * dt)}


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


class PDEPlant:
    """A PDE plant of scenario sc (``ARZPlant`` for plant "nonlinear", ``LinearPlant`` for "linear") with
    its state, as the loop's ``Plant``: actuators outlet (default q*) and inlet; the numerics are the
    plants' own (``advance``, ``measure``). reset builds the scenario's initial condition (no random
    choice: the seed is unused). set_inflow_boost(f) makes the boundary inflow f q* (``InflowPulse``)."""

    actuators = ("outlet", "inlet")

    def __init__(self, sc: Scenario):
        self.sc = sc
        self._base = make_plant(sc)
        self._plant = self._base
        self._boosted: dict[float, object] = {}
        self.x = self._base.x
        self.dx = self._base.dx
        eq = sc.eq
        self.equilibrium = (eq.rho_star, eq.v_star)
        self.defaults = {"outlet": eq.q_star}
        self._state = None

    @property
    def state(self):
        """The plant's state (``ARZState`` or ``LinearState``); one left as fields (``put_fields``) is made into
        its ARZState when read."""
        s = self._state
        if type(s) is tuple:
            s = self._state = ARZState(*s)
        return s

    @state.setter
    def state(self, s) -> None:
        self._state = s

    def held_state(self):
        """The state as held, without making it: an ARZState (LinearState) or the tuple ``put_fields`` left."""
        return self._state

    def put_fields(self, fields: tuple) -> None:
        """Set the state as ARZState's fields (t, rho, y, q_out, saturated, q_in, queue): a compiled step's
        (``cosim.envs.core.ARZEnv``), made into the object only when someone reads ``state``."""
        self._state = fields

    @property
    def t(self) -> float:
        return 0.0 if self.state is None else self.state.t

    def reset(self, seed: int = 0) -> None:
        self._plant = self._base
        self.state = initial_state(self.sc, self._base)

    def measure(self) -> Measurement:
        return self._plant.measure(self.state)

    def step(self, commands: Mapping[str, float], dt: float) -> dict:
        q_in = commands.get("inlet")
        if q_in is None:
            s = self._state = self._plant.advance(self.state, commands["outlet"], dt)
        else:
            s = self._state = self._plant.advance(self.state, commands["outlet"], dt, q_in=q_in)
        return {"outlet": s.q_out}

    def set_inflow_boost(self, factor: float | None) -> None:
        if factor is None:
            self._plant = self._base
            return
        if factor not in self._boosted:
            self._boosted[factor] = self._base.with_inflow(self.sc.eq.q_star * factor)
        self._plant = self._boosted[factor]

    def stable_dt(self, cfl: float = 0.9) -> float:
        return self._base.stable_dt(self.state, cfl)

    def close(self) -> None:
        pass

    def extras(self, periods_done: int, complete: bool) -> dict:
        return {}

    def meta(self, record: dict) -> dict:
        """saturated_steps: commands the actuator limits changed plus those the plant could not attain;
        limited_steps; the inlet's queue at the end and its cost (``inlet_cost``)."""
        q_cmd, q_out = record["commands"]["outlet"], record["achieved"]["outlet"]
        q_star = self.sc.eq.q_star
        limited = record["limited"]
        return {"saturated_steps": int(limited) + int(np.sum(np.abs(q_out - q_cmd) > 1e-9 * max(1.0, q_star))),
                "limited_steps": int(limited),
                "inlet_queue_final_veh": float(getattr(self.state, "queue", 0.0)),
                **inlet_cost(record["commands"]["inlet"], record["dt"], q_star)}

    def run_compiled(self, controller, dt, n, limits, t_rec, rho_rec, v_rec, q_cmd, q_out) -> tuple[int, int, float]:
        """The compiled loop (``_fused_loop``) from the current state: (steps done, limited, controller s);
        none without outlet limits (the compiled loop clips to them)."""
        if limits is None:
            return 0, 0, 0.0
        k, self.state, limited, ctrl_s = _fused_loop(self._plant, self.state, controller, dt, n, limits, t_rec,
                                                    rho_rec, v_rec, q_cmd, q_out)
        return k, limited, ctrl_s


def pde_limits(sc: Scenario) -> dict[str, ActuatorLimits]:
    """The scenario's actuator limits: outlet [q_min, q_max], inlet [q_in_min, q_in_max] held inlet_hold s."""
    return {"outlet": ActuatorLimits(sc.q_min, sc.q_max),
            "inlet": ActuatorLimits(sc.q_in_min, sc.q_in_max, sc.inlet_hold)}


def simulate(sc, controller: Controller, horizon: float | None = None, control_period_s: float | None = None, *,
             record_every: int = 1, sensing_window: float | None = None, compiled: bool = True,
             seed: int = 0, limits=None, on_error: str = "raise", save_to=None) -> Result:
    """The closed loop (``cosim.loop.closed_loop``) of a PDE scenario or of any plant.

    sc a Scenario: the PDE plant of the scenario (``PDEPlant``) with its actuator limits (``pde_limits``),
    its inflow pulse as an ``InflowPulse`` wrapper, horizon sc.T and the scenario's control period
    (``control_period``: sc.dt, or 0.9 of the CFL limit of the initial state, INLET_CFL for controllers
    that command the inlet). sc a Plant: horizon and control_period_s are needed.

    sensing_window: None (default): the controller sees the plant's state at the control instant;
    a window (s): it sees the measurement averaged over the last round(window / dt) control periods
    (``SensingWindow``, Edie's definitions as in the SUMO plant's sensing). The recorded fields are
    the plant's own in both cases.
    compiled: run the compiled loop where it applies (``_fused_loop``); False keeps the Python loop for
    every step (the same numbers: for tests and the benchmark's comparison)."""
    kw = dict(record_every=record_every, sensing_window=sensing_window, compiled=compiled, seed=seed,
              on_error=on_error, save_to=save_to)
    if not isinstance(sc, Scenario):
        if horizon is None or control_period_s is None:
            raise ValueError("simulate(plant, controller, horizon, control_period): give the horizon and the period (s)")
        return closed_loop(sc, controller, horizon, control_period_s, limits=limits, **kw)
    pde = PDEPlant(sc)
    pde.reset()
    inlet = "inlet" in getattr(controller, "actuators", ())
    dt = control_period_s if control_period_s is not None else control_period(sc, pde._base, pde.state,
                                                                                INLET_CFL if inlet else 0.9)
    plant = pde
    if sc.inflow_pulse is not None:
        size, start, dur = sc.inflow_pulse
        plant = InflowPulse(pde, size, start, dur)
    return closed_loop(plant, controller, sc.T if horizon is None else horizon, dt,
                       limits=pde_limits(sc) if limits is None else limits, scenario=sc.to_dict(), **kw)
