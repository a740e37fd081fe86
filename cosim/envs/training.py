"""Learned baselines: Stable-Baselines3 PPO on the project's environments (``cosim train ppo-arz|ppo-sumo``).

- ppo-arz: cosim/ARZ-v0 over the paper's scenario and the three demand presets (paper-nominal,
  demand-high, demand-medium, demand-low) and the four initial conditions, one pair drawn per episode;
  reward l2, full sensing, each scenario's default control period and horizon (300 s).
- ppo-sumo: cosim/SUMO-ramp-v0 on sumo-ngsim-idm, development seeds 1-20 only, reward
  stop_and_go, 30 s control period, 3 t_F horizon; its envs run in their own processes (SubprocVecEnv).

Both are seeded (--seed: the policy's initialization, the environments' draws), show progress, stop at
--timesteps or at the wall-clock budget (--budget-min, counted over resumed runs too), whichever comes
first, and save an SB3 checkpoint of the whole training state (``out/train/<file>.ckpt/last.zip``, or
beside --out, with ``progress.json``) at every rollout; --resume continues from it. The result is a policy checkpoint
(``models.rl``: the deterministic actor's weights, its spaces and how they were made; loaded with
torch weights_only) at ``out/train/<name>.pt``, or at models/weights/ with --install, and a JSON of the
training beside it.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv
from tqdm import tqdm

from cosim.scenarios import IC_NAMES
from models.jsonio import write_json
from models.rl import POLICY_FORMAT, POLICY_KIND
from models.operators.shipped import WEIGHTS_DIR

from .core import ARZEnv

from .sumo import DEV_SEEDS, SumoEnv

TRAIN_OUT = Path("out/train")
PDE_TRAIN_SCENARIOS = ("paper-nominal", "demand-high", "demand-medium", "demand-low")
PPO_SUMO_SCENARIO = "sumo-ngsim-idm"
NET_ARCH = (64, 64)
POLICY_FILES = {"ppo-arz": "ppo_arz.pt", "ppo-sumo": "ppo_sumo.pt"}


@dataclass(frozen=True)
class Recipe:
    """One learned baseline: its env (class and keyword arguments), family ("pde"/"sumo"), how its actions
    scale (PDE: each scenario's own limits; SUMO: the meter's range, stored), PPO's settings, defaults."""

    name: str
    family: str
    env_kwargs: dict
    n_envs: int
    timesteps: int
    budget_min: float
    ppo: dict = field(default_factory=dict)


RECIPES = {
    "ppo-arz": Recipe("ppo-arz", "pde", {"scenario": PDE_TRAIN_SCENARIOS, "ic": IC_NAMES, "reward": "l2"},
                      n_envs=1, timesteps=1_500_000, budget_min=25.0,
                      ppo=dict(n_steps=2048, batch_size=256, n_epochs=5, gamma=0.995, learning_rate=3e-4,
                               policy_kwargs={"log_std_init": -1.0})),
    # trained on sumo-ngsim-idm (four lanes, about 4 times faster to simulate than the default); on another plant
    # its actions are scaled over that plant's meter range (cosim.controllers)
    "ppo-sumo": Recipe("ppo-sumo", "sumo", {"scenario": PPO_SUMO_SCENARIO, "reward": "stop_and_go", "seeds": DEV_SEEDS},
                       n_envs=1, timesteps=15_000, budget_min=45.0,
                       ppo=dict(n_steps=68, batch_size=34, n_epochs=10, gamma=0.95, learning_rate=3e-4,
                                policy_kwargs={"log_std_init": -1.0})),
}


def make_env(recipe: Recipe):
    if recipe.family == "pde":
        return ARZEnv(**recipe.env_kwargs)
    return SumoEnv(**recipe.env_kwargs)


class _Progress(BaseCallback):
    """A progress bar over timesteps, the mean return of the last episodes, the checkpoint at every
    rollout, and the stop at the wall-clock budget (seconds left, counted from the start of this run)."""

    def __init__(self, total: int, done: int, seconds_left: float, ckpt: Path, state: dict, show: bool):
        super().__init__()
        self.total, self.seconds_left, self.ckpt, self.state = total, seconds_left, ckpt, state
        self.t0 = time.perf_counter()
        self.bar = tqdm(total=total, initial=done, unit="step", disable=not show, file=sys.stderr, desc="ppo")
        self.returns: list[float] = []
        self.stopped_by_budget = False

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        for info in self.locals.get("infos", ()):
            if "episode" in info:
                self.returns.append(float(info["episode"]["r"]))
        if self.elapsed() >= self.seconds_left:
            self.stopped_by_budget = True
            return False
        return True

    def _on_rollout_end(self) -> None:
        if self.returns:
            self.bar.set_postfix(mean_return=f"{np.mean(self.returns[-20:]):.4g}", episodes=len(self.returns))
        self.save()

    def save(self) -> None:
        self.ckpt.mkdir(parents=True, exist_ok=True)
        tmp = self.ckpt / "last.tmp.zip"
        self.model.save(tmp)
        os.replace(tmp, self.ckpt / "last.zip")
        self.state.update(timesteps=int(self.model.num_timesteps), wall_s=self.state["wall_before_s"] + self.elapsed(),
                          episodes=self.state["episodes_before"] + len(self.returns),
                          last_returns=self.returns[-20:])
        write_json(self.ckpt / "progress.json", self.state, indent=2)

    def _on_training_end(self) -> None:
        self.bar.close()


def output_path(name: str, out: str | None, install: bool) -> Path:
    """Where the policy goes: --out, the shipped file with --install, else out/train/<file>."""
    if out:
        return Path(out)
    return (WEIGHTS_DIR if install else TRAIN_OUT) / POLICY_FILES[name]


def _vec_env(recipe: Recipe, seed: int):
    if recipe.family == "sumo":  # libsumo: one simulation per process
        return make_vec_env(lambda: make_env(recipe), n_envs=recipe.n_envs, seed=seed, vec_env_cls=SubprocVecEnv,
                            vec_env_kwargs={"start_method": "spawn"})
    return make_vec_env(lambda: make_env(recipe), n_envs=recipe.n_envs, seed=seed)


def train(name: str, *, timesteps: int | None = None, budget_min: float | None = None, seed: int = 0,
          out: str | None = None, install: bool = False, resume: bool = False, progress: bool = True,
          threads: int = 1) -> dict:
    """Train the learned baseline `name` (see the module docstring); returns the training record."""
    recipe = RECIPES[name]
    total = int(recipe.timesteps if timesteps is None else timesteps)
    budget_s = 60.0 * float(recipe.budget_min if budget_min is None else budget_min)
    path = output_path(name, out, install)
    ckpt = path.with_suffix(".ckpt") if out else TRAIN_OUT / Path(POLICY_FILES[name]).with_suffix(".ckpt")
    if resume and not (ckpt / "last.zip").is_file():
        raise FileNotFoundError(f"--resume: no checkpoint at {ckpt / 'last.zip'} (train without --resume first)")
    torch.set_num_threads(max(1, int(threads)))
    env = _vec_env(recipe, seed)
    state = {"name": name, "seed": seed, "timesteps_target": total, "budget_s": budget_s,
             "wall_before_s": 0.0, "episodes_before": 0}
    try:
        if resume:
            pj = ckpt / "progress.json"
            prev = json.loads(pj.read_text()) if pj.is_file() else {}
            state.update(wall_before_s=float(prev.get("wall_s", 0.0)), episodes_before=int(prev.get("episodes", 0)))
            model = PPO.load(ckpt / "last.zip", env=env, device="cpu")
        else:
            model = PPO("MlpPolicy", env, seed=seed, device="cpu", verbose=0,
                        **{**recipe.ppo, "policy_kwargs": {**recipe.ppo["policy_kwargs"], "net_arch": list(NET_ARCH)}})
        done = int(model.num_timesteps)
        left_s = budget_s - state["wall_before_s"]
        cb = _Progress(total, done, left_s, ckpt, state, progress)
        if done < total and left_s > 0:
            model.learn(total_timesteps=total - done, callback=cb, reset_num_timesteps=False)
            cb.save()
        record = {**state, "timesteps": int(model.num_timesteps), "stopped_by_budget": cb.stopped_by_budget,
                  "recipe": {"env_kwargs": recipe.env_kwargs, "n_envs": recipe.n_envs, "ppo": recipe.ppo,
                             "net_arch": list(NET_ARCH)}}
        record["wall_s"] = state.get("wall_s", state["wall_before_s"])
        export_policy(model, recipe, path, record)
    finally:
        env.close()
    return {**record, "policy": str(path), "checkpoint": str(ckpt / "last.zip")}


def actor_state_dict(model: PPO) -> dict:
    """The deterministic actor of an SB3 PPO MlpPolicy as ``models.rl.actor_network`` keys."""
    pol = model.policy
    sd = {f"0.{k}": v.detach().cpu().clone() for k, v in pol.mlp_extractor.policy_net.state_dict().items()}
    sd.update({f"1.{k}": v.detach().cpu().clone() for k, v in pol.action_net.state_dict().items()})
    return sd


def export_policy(model: PPO, recipe: Recipe, path: Path, record: dict) -> None:
    """Write the policy checkpoint (torch, plain types only) and its JSON beside it."""
    scaling = "scenario" if recipe.family == "pde" else _sumo_scaling(recipe)
    ck = {"format_version": POLICY_FORMAT, "kind": POLICY_KIND, "name": recipe.name, "family": recipe.family,
          "obs_dim": int(model.observation_space.shape[0]), "act_dim": int(model.action_space.shape[0]),
          "net_arch": list(NET_ARCH), "sensing": recipe.env_kwargs.get("sensing", "full"),
          "actuators": ["outlet"], "scaling": scaling, "actor": actor_state_dict(model),
          "env": {"id": "cosim/ARZ-v0" if recipe.family == "pde" else "cosim/SUMO-ramp-v0",
                  "kwargs": {k: list(v) if isinstance(v, tuple) else v for k, v in recipe.env_kwargs.items()}},
          "train": {k: v for k, v in record.items() if k in ("seed", "timesteps", "wall_s", "episodes", "budget_s",
                                                              "timesteps_target", "stopped_by_budget")}}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(ck, tmp)
    os.replace(tmp, path)
    write_json(path.with_suffix(".json"), {k: v for k, v in ck.items() if k != "actor"} | {"record": record}, indent=2)


def _sumo_scaling(recipe: Recipe) -> dict:
    """The SUMO env's action scaling (the meter's outflow range), without starting SUMO."""
    env = SumoEnv(**recipe.env_kwargs)
    d = env.scaling.to_dict()
    env.close()
    return d

