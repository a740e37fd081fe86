"""The SUMO ramp-metering plant as a gymnasium environment (cosim/SUMO-ramp-v0, cosim/SUMO-ramp-vsl-v0):
``SumoEnv`` over ``cosim.sumo.runner.SumoLoopPlant``, with the observation, action and rewards of
``cosim.envs.core`` (the normalisation and the design model are the scenario's design calibration, as for
every controller of ``cosim sumo-compare``).

Seeds: every reset draws the SUMO seed (the demand draw and SUMO's --seed) from ``seeds`` (default the
development seeds 1-20) with the env's seeded generator, so reset(seed=s) repeats the same SUMO seed and
demand; options={"sumo_seed": k} runs seed k. Each reset restarts SUMO and runs the scenario's warm-up.
libsumo runs one simulation per process: a second SUMO env running in the same process is refused;
vectorise with gymnasium.vector.AsyncVectorEnv or stable_baselines3 SubprocVecEnv (one process per env).
``close()`` stops SUMO.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from cosim.metrics import sumo_summary
from cosim.scenarios import scenario_from_calibration
from cosim.sumo.detector_sensing import interval
from cosim.sumo.runner import SumoLoopPlant
from cosim.sumo.scenarios import DEFAULT_SCENARIO, load_sumo_scenario, scenario_calibration
from models.rl import ActionScaling, default_limits

from .core import PlantEnv, _names

DEV_SEEDS = tuple(range(1, 21))  # the development seeds (training and tuning; not the evaluation's)
DEFAULT_PERIOD = 30.0  # s, the control period of `cosim sumo` (= the Edie sensing window)
HORIZON_T_F = 3.0  # default horizon: this many t_F of the design model, in whole control periods
_RUNNING: set[int] = set()  # ids of the SUMO envs with a simulation in this process


def default_horizon(t_F: float, dt: float) -> float:
    return float(math.ceil(HORIZON_T_F * t_F / dt - 1e-9) * dt)


class SumoEnv(PlantEnv):
    """One SUMO scenario (a preset name or file). control_period (s, default 30), horizon (s after the
    warm-up; default 3 t_F of the design model in whole periods), sensing, reward, actuators ("outlet",
    or ("outlet", "inlet") on a scenario with a VSL zone), seeds (the SUMO seeds drawn per episode)."""

    def __init__(self, scenario: str = DEFAULT_SCENARIO, *, control_period: float = DEFAULT_PERIOD,
                 horizon: float | None = None, sensing: str = "full", reward: str = "stop_and_go",
                 actuators: Sequence[str] = ("outlet",), seeds: Sequence[int] = DEV_SEEDS, dt_fine: float = 10.0):
        acts = _names(actuators, ("outlet", "inlet"), "actuator")
        if "outlet" not in acts:
            raise ValueError("actuators: the SUMO plant needs the outlet ('outlet' or 'outlet,inlet')")
        config = load_sumo_scenario(scenario)
        if "inlet" in acts and not config.network.has_vsl:
            raise ValueError(f"actuator inlet: scenario {scenario!r} has no VSL zone (use {DEFAULT_SCENARIO}-vsl)")
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError(f"control_period must be a positive number of seconds, got {control_period!r}")
        self.seeds = tuple(int(s) for s in seeds)
        if not self.seeds or min(self.seeds) < 0:
            raise ValueError(f"seeds must be non-negative integers, got {seeds!r}")
        self.design = scenario_from_calibration(scenario_calibration(scenario))
        eq = self.design.eq
        self.dt = float(control_period)
        T = default_horizon(self.design.model.t_F, self.dt) if horizon is None else float(horizon)
        self.n = int(round(T / self.dt))
        if self.n < 1 or abs(self.n * self.dt - T) > 1e-6 * max(T, 1.0):
            raise ValueError(f"horizon {T!r} s must be a positive whole number of control periods of {self.dt:g} s")
        config = replace(config, demand=replace(config.demand, horizon=config.warmup + T + 60.0))
        if config.loops and config.loop_period is None and int(round(self.dt / config.step_length)) > 0:
            config = replace(config, loop_period=interval(config.warmup, config.step_length, self.dt))
        self.config, self.scenario, self.T = config, scenario, T
        self.equilibrium = (eq.rho_star, eq.v_star)
        self.L = config.network.segment_length
        lo, hi = config.meter.outflow_range()
        limits = {"outlet": (max(lo, 0.0), hi), "inlet": default_limits(eq.q_star)}
        self.scaling = ActionScaling(acts, [limits[a][0] for a in acts], [limits[a][1] for a in acts])
        nx = int(round(self.L / config.sensing.dx))
        super().__init__(sensing, reward, nx, self.design.fd.rho_m / eq.rho_star,
                         float(self.design.fd.V(0.0)) / eq.v_star, acts)
        self.plant = SumoLoopPlant(config, T=T, dt_fine=dt_fine)
        self.plant_seed = self.seeds[0]

    def _prepare(self, seed, options) -> None:
        others = _RUNNING - {id(self)}
        if others:
            raise RuntimeError("libsumo runs one simulation per process and another SUMO env is running here: "
                               "vectorise with gymnasium.vector.AsyncVectorEnv or stable_baselines3 SubprocVecEnv")
        if "sumo_seed" in options:
            self.plant_seed = int(options["sumo_seed"])
        else:
            self.plant_seed = self.seeds[int(self.np_random.integers(len(self.seeds)))]
        _RUNNING.add(id(self))

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        log = self.plant.plant.log
        for k in ("ramp_queue", "q_in", "q_bottleneck"):
            if log.get(k) and math.isfinite(log[k][-1]):  # (NaN: not measured in this mode; left out)
                info[k] = float(log[k][-1])
        if terminated or truncated:
            _RUNNING.discard(id(self))
        return obs, reward, terminated, truncated, info

    def _queue(self) -> float:
        q = self.plant.plant.log.get("ramp_queue")
        return float(q[-1]) if q else 0.0

    def _scenario_dict(self) -> dict:
        return {"plant": "sumo", **self.config.to_dict()}

    def _summarizer(self):
        seed = self.plant_seed
        return lambda res: {"sumo_seed": seed, **sumo_summary(res)}

    def close(self) -> None:
        super().close()
        _RUNNING.discard(id(self))
