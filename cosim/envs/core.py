"""Gymnasium environments over the loop's ``Plant`` protocol: ``PlantEnv`` (what every plant's env
shares) and ``ARZEnv`` (the nonlinear ARZ plant and the linearized plant, ``cosim.simulate.PDEPlant``).

Observation: the measurement every controller sees, normalised by the equilibrium (``models.rl.observe``):
(rho/rho* - 1, v/v* - 1) per cell (sensing "full", 2 nx entries) or at the first and last cell (sensing
"boundary", 4 entries), float32, in the Box [-1, 2 rho_m/rho* - 1] for densities and [-1, 2 V(0)/v* - 1]
for speeds (rho, v >= 0; values beyond twice the jam density or the free-flow speed are clipped).
Action: one entry per actuator in [-1, 1], mapped linearly onto the actuator's limits (veh/s;
``models.rl.ActionScaling``; on the PDE plants the scenario's [q_min, q_max], and [q_min, 2 q* - q_min]
where q_max is unbounded, so that 0 is q*, the open loop). An inlet command is held ``inlet_hold`` s as
in the closed loop. Reward: ``cosim.envs.rewards`` by name. An episode is ``horizon`` s in control
periods of ``control_period`` s and is truncated at the horizon; a plant failure (a blow-up, a CFL
violation) terminates it with the reward of the initial state held for the periods left (info "failure").
info: the step's reward metrics, the applied commands and achieved values (veh/s), the time; at the end
of an episode ``summary``, the figures the project reports for the run (``cosim.metrics.summary`` and
the traffic indices on the PDE plants, ``cosim.metrics.sumo_summary`` on SUMO) of the episode's
``Result`` (``PlantEnv.result()``), an ``EpisodeSummary`` computed when first read.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from time import perf_counter

import gymnasium as gym
import numpy as np

from cosim import metrics
from cosim.loop import Result, relative_norm
from cosim.scenarios import IC_NAMES, InitialCondition, get_scenario
from cosim.simulate import PDEPlant, control_period, pde_limits
from models.arz import ARZPlant, CFLError, PlantBlowUp
from models.rl import ActionScaling, check_sensing, default_limits, observation_size, observe

from .rewards import Transition, reward_function

try:
    from models import _arz_numba as _nb
except ImportError:  # numba absent: every step through the plant's own step
    _nb = None

PLANT_FAILURES = (PlantBlowUp, CFLError, FloatingPointError)
CFL = 0.9  # the Courant number ARZPlant.advance plans its substeps at (its default)


def observation_space(nx: int, sensing: str, rho_max_rel: float, v_max_rel: float) -> gym.spaces.Box:
    """The Box of the observation (see the module docstring): rho_max_rel = rho_m / rho*, v_max_rel = V(0) / v*."""
    n = observation_size(nx, sensing) // 2
    high = np.concatenate([np.full(n, 2.0 * rho_max_rel - 1.0), np.full(n, 2.0 * v_max_rel - 1.0)]).astype(np.float32)
    return gym.spaces.Box(low=-np.ones(2 * n, dtype=np.float32), high=high, dtype=np.float32)


@dataclass(frozen=True)
class EpisodeRecord:
    """An episode's records as ``PlantEnv`` took them (see ``PlantEnv._freeze``); result() builds its Result."""

    scenario: dict
    actuators: str
    t: np.ndarray
    x: np.ndarray
    rho: np.ndarray
    v: np.ndarray
    commands: dict
    achieved: dict
    equilibrium: tuple | None
    dx: float
    dt: float
    periods_done: int
    periods_planned: int
    wall_s: float
    meta: dict
    extras: dict

    def result(self) -> Result:
        eq, k = self.equilibrium, self.periods_done
        rel = relative_norm(self.rho, self.v, eq[0], eq[1], self.dx) if eq is not None else None
        q_in = self.commands.get("inlet")
        return Result(self.scenario, f"env:{self.actuators}", self.t, self.x, self.rho, self.v,
                      self.commands["outlet"], self.achieved["outlet"], rel,
                      timings={"dt": self.dt, "steps": k, "wall_s": self.wall_s, "controller_s": 0.0,
                               "per_step_controller_s": 0.0}, meta=self.meta,
                      q_in_cmd=None if q_in is None or np.isnan(q_in).all() else q_in, commands=self.commands,
                      summary={"complete": k >= self.periods_planned, "error": None, "periods_done": k,
                               "periods_planned": self.periods_planned}, extras=self.extras)


class EpisodeSummary(Mapping):
    """info["summary"]: the figures the project reports for the episode (a read-only mapping), computed from
    its record when first read, so that an episode whose summary nobody reads does not pay for it (on the
    PDE, the traffic indices over every cell and period cost about an eighth of the episode's steps).
    Pickled and deep-copied as a plain dict (a vectorised env's worker sends the figures); ``dict(s)`` for
    ``json.dumps``."""

    __slots__ = ("_record", "_make", "_figures")

    def __init__(self, record: EpisodeRecord, make):
        self._record, self._make, self._figures = record, make, None

    def _get(self) -> dict:
        if self._figures is None:
            self._figures = self._make(self._record.result())
            self._record = self._make = None
        return self._figures

    def __getitem__(self, key):
        return self._get()[key]

    def __iter__(self):
        return iter(self._get())

    def __len__(self) -> int:
        return len(self._get())

    def __repr__(self) -> str:
        return repr(self._get())

    def __reduce__(self):
        return dict, (self._get(),)


class PlantEnv(gym.Env):
    """The environment of one plant (a ``cosim.loop.Plant``); subclasses build the plant and its scenario
    in ``_prepare(seed, options)`` and set: plant, equilibrium (rho*, v*), L, scaling (``ActionScaling``),
    dt, n (periods of the episode), holds (actuator -> s), plant_seed."""

    metadata = {"render_modes": []}

    def __init__(self, sensing: str, reward: str, nx: int, rho_max_rel: float, v_max_rel: float,
                 actuators: Sequence[str]):
        check_sensing(sensing)
        self.sensing, self.reward_name, self._reward = sensing, reward, reward_function(reward)
        self.observation_space = observation_space(nx, sensing, rho_max_rel, v_max_rel)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (len(actuators),), dtype=np.float32)
        self._obs = np.empty(observation_size(nx, sensing), dtype=np.float32)
        self._low, self._high = self.observation_space.low, self.observation_space.high
        self.plant = None
        self.holds: dict[str, float] = {}
        self._k = 0
        self._done = True

    # -- what a subclass provides
    def _prepare(self, seed: int | None, options: dict) -> None:
        raise NotImplementedError

    def _queue(self) -> float:
        return 0.0

    def _episode_started(self) -> None:
        """Called by reset once the episode's records are allocated."""

    # -- the gymnasium interface
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._prepare(seed, dict(options or {}))
        self.plant.reset(self.plant_seed)
        m = self.plant.measure()
        self._k, self._done, self._wall = 0, False, 0.0
        self._held: dict[str, float] = {}
        self._changed: dict[str, float] = {}
        self._t = np.empty(self.n + 1)
        self._rho = np.empty((self.n + 1, m.rho.size))
        self._v = np.empty((self.n + 1, m.v.size))
        self._cmd = {a: np.full(self.n, np.nan) for a in self.plant.actuators}
        self._got = {a: np.full(self.n, np.nan) for a in self.plant.actuators}
        self._t[0], self._rho[0], self._v[0] = m.t, m.rho, m.v
        self._episode_started()
        self._r0 = self._reward(self._transition(m))[0]
        return self._observe(m), {"t": m.t, "control_period_s": self.dt, "periods": self.n}

    def step(self, action):
        if self._done:
            raise RuntimeError("step after the episode ended: call reset()")
        w0 = perf_counter()
        commands = self._hold(self.scaling.to_commands(action))
        try:
            achieved = self.plant.step(commands, self.dt)
            m = self.plant.measure()
        except PLANT_FAILURES as e:
            self._done = True
            left = self.n - self._k
            return self._obs.copy(), float(self._r0 * left), True, False, {
                "failure": f"{type(e).__name__}: {e}", "commands": commands, "periods_left": left,
                "summary": self._episode_summary()}
        self._record(commands, achieved, m.t)
        self._rho[self._k], self._v[self._k] = m.rho, m.v
        reward, info = self._reward(self._transition(m))
        info.update(t=m.t, commands=commands, achieved=dict(achieved))
        truncated = self._k >= self.n
        self._wall += perf_counter() - w0
        if truncated:
            self._done = True
            info["summary"] = self._episode_summary()
        return self._observe(m), reward, False, truncated, info

    def close(self) -> None:
        if self.plant is not None:
            self.plant.close()

    # -- helpers
    def _record(self, commands: dict[str, float], achieved: dict[str, float], t: float) -> None:
        """The period's commands and achieved values and its end time t (the fields are the caller's)."""
        k = self._k
        for a, q in commands.items():
            self._cmd[a][k] = q
        for a, q in achieved.items():
            self._got[a][k] = q
        self._k = k + 1
        self._t[k + 1] = t

    def _observe(self, m) -> np.ndarray:
        o = observe(m, self.equilibrium[0], self.equilibrium[1], self.sensing, out=self._obs)
        o.clip(self._low, self._high, out=o)
        return o.copy()

    def _transition(self, m) -> Transition:
        return Transition(m, self.equilibrium[0], self.equilibrium[1], self.plant.dx, self.L, self.dt, self._queue())

    def _hold(self, commands: dict[str, float]) -> dict[str, float]:
        """An actuator with a hold time keeps its value until hold s have passed since its last change."""
        if not self.holds:
            return commands
        t = self._k * self.dt
        for a, hold in self.holds.items():
            if a in commands:
                if a in self._held and t < self._changed[a] + hold - 1e-9:
                    commands[a] = self._held[a]
                else:
                    self._held[a], self._changed[a] = commands[a], t
        return commands

    def result(self, scenario: dict | None = None) -> Result:
        """The episode so far as a ``cosim.loop.Result`` (as ``closed_loop`` records it), the plant closed
        at the end of an episode for its extras."""
        return self._freeze(scenario).result()

    def _freeze(self, scenario: dict | None = None) -> EpisodeRecord:
        """What ``result()`` is made of, taken now (the plant's meta and extras; views of the records, which
        the next reset does not touch: it allocates new ones); the plant closed at the end of an episode."""
        k = self._k
        cmd = {a: c[:k] for a, c in self._cmd.items()}
        got = {a: g[:k] for a, g in self._got.items()}
        complete = k >= self.n
        if complete:
            self.plant.close()
        meta = self.plant.meta({"commands": cmd, "achieved": got, "dt": self.dt, "limited": 0})
        return EpisodeRecord(dict(scenario if scenario is not None else self._scenario_dict()),
                             "+".join(self.scaling.actuators), self._t[:k + 1], self.plant.x.copy(),
                             self._rho[:k + 1], self._v[:k + 1], cmd, got, getattr(self.plant, "equilibrium", None),
                             self.plant.dx, self.dt, k, self.n, self._wall, meta, self.plant.extras(k, complete))

    def _episode_summary(self) -> EpisodeSummary:
        """info["summary"] of the episode's last step: computed when first read."""
        return EpisodeSummary(self._freeze(), self._summarizer())

    def _summarizer(self):
        """A function of the episode's Result giving its summary, with what it needs of the env taken now."""
        return lambda res: {}

    def _scenario_dict(self) -> dict:
        return {}


def _names(value, allowed: Sequence[str], what: str) -> tuple[str, ...]:
    vals = (value,) if isinstance(value, str) else tuple(value)
    if not vals:
        raise ValueError(f"{what}: give at least one")
    for v in vals:
        if allowed and v not in allowed:
            raise ValueError(f"unknown {what} {v!r}; allowed: {', '.join(allowed)}")
    return vals


class ARZEnv(PlantEnv):
    """The PDE plant of a scenario (``cosim.simulate.PDEPlant``): plant "nonlinear" (cosim/ARZ-v0) or
    "linear" (cosim/ARZ-linear-v0).

    scenario: a PDE scenario name (or calibration .json), or a list of them, one drawn per episode (with
    the env's seeded generator, uniformly); ic: an initial condition name or a list, drawn the same way
    (default: each scenario's own); options of reset: {"scenario": name, "ic": name} pick one.
    control_period (s; None: the scenario's default, 0.9 of the CFL limit of the initial state); horizon
    (s; None: the scenario's T); nx: cells; sensing "full" or "boundary"; reward (``cosim.envs.rewards``);
    actuators: ("outlet",) (default) or ("outlet", "inlet"). The plant is deterministic: the same seed
    gives the same episode, bit for bit."""

    def __init__(self, scenario="paper-nominal", *, plant: str = "nonlinear", ic=None, control_period: float | None = None,
                 horizon: float | None = None, nx: int | None = None, sensing: str = "full", reward: str = "l2",
                 actuators: Sequence[str] = ("outlet",)):
        acts = _names(actuators, ("outlet", "inlet"), "actuator")
        if "outlet" not in acts:
            raise ValueError("actuators: the PDE plants need the outlet ('outlet' or 'outlet,inlet')")
        self.scenarios = _names(scenario, (), "scenario")
        self.ics = None if ic is None else _names(ic, IC_NAMES, "initial condition")
        for v, what in ((control_period, "control_period"), (horizon, "horizon")):
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{what} must be a positive number of seconds, got {v!r}")
        over = {"plant": plant, **({"nx": int(nx)} if nx is not None else {})}
        self._base = {n: get_scenario(n, **over) for n in self.scenarios}  # refuses unknown names here
        first = self._base[self.scenarios[0]]
        rho_rel = max(s.fd.rho_m / s.rho_star for s in self._base.values())
        v_rel = max(float(s.fd.V(0.0)) / s.eq.v_star for s in self._base.values())
        self.actuators_used = acts
        self._period, self._horizon = control_period, horizon
        super().__init__(sensing, reward, first.nx, rho_rel, v_rel, acts)
        self.sc = None
        self._plants: dict = {}

    def _pick(self, options: dict, key: str, values):
        if key in options:
            return options[key]
        return values[int(self.np_random.integers(len(values)))] if len(values) > 1 else values[0]

    def _prepare(self, seed, options) -> None:
        name = self._pick(options, "scenario", self.scenarios)
        if name not in self._base:
            self._base[name] = get_scenario(name, plant=self._base[self.scenarios[0]].plant)
        sc = self._base[name]
        if self.ics is not None or "ic" in options:
            sc = sc.with_(ic=InitialCondition(self._pick(options, "ic", self.ics or IC_NAMES)))
        self.sc = sc
        key = (name, sc.ic.kind)
        if key not in self._plants:  # a plant per scenario and initial condition (its numerics built once)
            self._plants[key] = PDEPlant(sc)
        self.plant = self._plants[key]
        self.plant.reset()
        self.equilibrium = self.plant.equilibrium
        self.L = sc.L
        T = self._horizon if self._horizon is not None else sc.T
        # the scenario's period for this horizon (a whole number of periods, as cosim.simulate.simulate)
        dt = self._period if self._period is not None else control_period(sc.with_(T=T), self.plant._base, self.plant.state)
        self.dt, self.n = float(dt), max(1, int(round(T / dt)))
        lim = pde_limits(sc)
        lows, highs = zip(*(default_limits(sc.eq.q_star, lim[a].q_min, lim[a].q_max) for a in self.actuators_used))
        self.scaling = ActionScaling(self.actuators_used, lows, highs)
        self.holds = {"inlet": sc.inlet_hold} if "inlet" in self.actuators_used and sc.inlet_hold > 0 else {}
        self.plant_seed = 0
        self._fast = self._compiled_step()

    def _compiled_step(self) -> tuple | None:
        """The arguments of the compiled step (``_arz_numba.env_period``: the plant's period, the observation
        and the l2 reward in one call) where it applies: the compiled nonlinear plant, the outlet alone, the
        l2 reward; None otherwise (every step through ``PlantEnv.step``)."""
        base = self.plant._base
        if not (isinstance(base, ARZPlant) and base._compiled is not None and _nb is not None
                and self.actuators_used == ("outlet",) and self.reward_name == "l2"):
            return None
        self._mid0, self._half0 = float(self.scaling.mid[0]), float(self.scaling.half[0])
        cfg = np.array([base.q_in, self.dt, base.dx, base.tau, CFL, base.cfl_max, *self.equilibrium])
        kind, prm = base._compiled
        return cfg, kind, prm, base._work, self.sensing == "boundary", np.stack([self._low, self._high])

    def _episode_started(self) -> None:
        if self._fast is not None:  # the compiled step writes into this episode's buffers
            q = np.full((2, self.n), np.nan)  # the outlet's commands and achieved outflows, as PlantEnv records them
            self._cmd["outlet"], self._got["outlet"] = q[0], q[1]
            self._fast_args = (*self._fast, self._obs, self._t, self._rho, self._v, q)
            self._smax = -1.0  # the state's largest characteristic speed, once a compiled step has it
            self._last_rho = None

    def step(self, action):
        """``PlantEnv.step``; on the compiled plant with the l2 reward, one compiled call per period (the same
        numbers: tests/test_envs.py), a period the compiled step cannot take redone through the plant's step."""
        if self._fast is None or self._done or type(action) is not np.ndarray or action.shape != (1,):
            self._smax = -1.0
            return super().step(action)
        w0 = perf_counter()
        a = action.item()
        q = self._mid0 + self._half0 * (-1.0 if a < -1.0 else (1.0 if a > 1.0 else a))  # ActionScaling.to_commands
        if q != q:  # a NaN action: refused by the plant's step
            self._smax = -1.0
            return super().step(action)
        f = self.plant.held_state()  # the fields this env's last step left, or a state object
        if type(f) is tuple:
            rho, y, t, queue = f[1], f[2], f[0], f[6]
        else:
            rho, y, t, queue = f.rho, f.y, f.t, f.queue
            if rho is not self._last_rho:  # not the state this env's last step made: its speed is not known
                self._smax = -1.0
        status, rho, y, t, queue, q_out, q_adm, sat, dr, dv, self._smax = _nb.env_period(
            rho, y, t, queue, q, self._smax, self._k, *self._fast_args)
        if status != 0:  # a period to re-plan or a plant error: redone by the plant's step (nothing was written)
            return super().step(action)
        self.plant.put_fields((t, rho, y, q_out, sat, q_adm, queue))
        self._last_rho = rho
        self._k += 1
        info = {"l2_rho": dr, "l2_v": dv, "t": t, "commands": {"outlet": q}, "achieved": {"outlet": q_out}}
        self._wall += perf_counter() - w0
        if self._k >= self.n:
            self._done = True
            info["summary"] = self._episode_summary()
            return self._obs.copy(), -(dr + dv), False, True, info
        return self._obs.copy(), -(dr + dv), False, False, info

    def _queue(self) -> float:
        return float(getattr(self.plant.state, "queue", 0.0))

    def _scenario_dict(self) -> dict:
        return self.sc.to_dict()

    def _summarizer(self):
        t_F = self.sc.model.t_F
        return lambda res: {**metrics.summary(res, t_F), **metrics.traffic_indices(res)}


def run_controller(env: PlantEnv, controller, seed: int = 0, options: dict | None = None) -> tuple[float, dict]:
    """One episode of env under a project controller (``command(t, m)``): its command each period, as
    the action that gives it (clipped to the env's limits). Returns (the episode's return, its summary)."""
    env.reset(seed=seed, options=options)
    controller.reset()
    total, info = 0.0, {}
    m = env.plant.measure()
    done = False
    while not done:
        c = controller.command(m.t, m)
        c = {"outlet": c} if not isinstance(c, dict) else c
        full = {a: c.get(a, env.plant.defaults.get(a, 0.0)) for a in env.scaling.actuators}
        _, r, te, tr, info = env.step(env.scaling.to_action(full))
        total += r
        done = te or tr
        m = env.plant.measure()
    return total, info.get("summary", {})
