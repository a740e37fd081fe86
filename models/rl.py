"""Learned boundary-control policies: the observation and action maps every RL environment and every
learned controller share, and a controller around a trained policy.

- ``observe(m, rho_star, v_star, sensing)``: the ``Measurement`` as the policy sees it, the cell fields
  normalised by the equilibrium: (rho/rho* - 1 per cell, then v/v* - 1 per cell) for sensing "full",
  the first and last cells only, (rho_0, rho_L, v_0, v_L) normalised the same way, for "boundary".
- ``ActionScaling``: actions in [-1, 1], one entry per actuator, mapped linearly onto the actuators'
  limits (veh/s): a = -1 is q_min, a = +1 is q_max.
- ``PolicyController``: a controller (``command(t, m)``, ``reset()``) that applies a policy (a callable
  observation -> action) to the measurement through the same two maps.
- ``load_policy(path, family)``: a shipped policy checkpoint (torch, ``weights_only=True``) as such a
  callable; refused in one line when missing, unreadable or of another kind.
"""

from __future__ import annotations

import math
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from .measurement import Measurement

SENSING = ("full", "boundary")
POLICY_FORMAT = 1  # of the policy checkpoints written by ``cosim train ppo-*``
POLICY_KIND = "ppo-policy"


def observation_size(nx: int, sensing: str) -> int:
    """Length of the observation vector for nx cells."""
    check_sensing(sensing)
    return 2 * nx if sensing == "full" else 4


def check_sensing(sensing: str) -> None:
    if sensing not in SENSING:
        raise ValueError(f"unknown sensing {sensing!r}; allowed: {', '.join(SENSING)}")


def observe(m: Measurement, rho_star: float, v_star: float, sensing: str = "full",
            out: np.ndarray | None = None) -> np.ndarray:
    """The normalised fields of a measurement (float32): see the module docstring. A NaN speed (an empty
    cell of a sensed field) reads as the equilibrium (0). out: a buffer of the right size to fill."""
    if sensing == "full":
        rho, v = m.rho, m.v
    else:
        rho, v = m.rho[[0, -1]], m.v[[0, -1]]
    n = rho.size
    if out is None:
        out = np.empty(2 * n, dtype=np.float32)
    np.divide(rho, rho_star, out=out[:n], casting="unsafe")
    np.divide(v, v_star, out=out[n:], casting="unsafe")
    out -= 1.0
    total = out.sum()
    if total != total:  # a NaN somewhere (the sum is the cheap test)
        np.nan_to_num(out, copy=False, nan=0.0)
    return out


class ActionScaling:
    """Actions in [-1, 1]^k <-> commands of k named actuators within their limits (veh/s)."""

    def __init__(self, actuators: Sequence[str], low: Sequence[float], high: Sequence[float]):
        self.actuators = tuple(actuators)
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        k = len(self.actuators)
        if k == 0 or self.low.shape != (k,) or self.high.shape != (k,):
            raise ValueError(f"need one (low, high) pair per actuator {self.actuators}, got {low!r}, {high!r}")
        if not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high)) and np.all(self.low >= 0)
                and np.all(self.high > self.low)):
            raise ValueError(f"actuator limits need finite 0 <= low < high (veh/s), got {low!r}, {high!r}")
        self.half = 0.5 * (self.high - self.low)  # action a -> mid + half a (per actuator)
        self.mid = 0.5 * (self.high + self.low)

    def to_commands(self, action) -> dict[str, float]:
        """name -> veh/s of an action (clipped to [-1, 1] first)."""
        a = np.asarray(action, dtype=float).reshape(-1)
        if a.size != len(self.actuators):
            raise ValueError(f"action has {a.size} entries, the actuators are {', '.join(self.actuators)}")
        q = (self.mid + self.half * np.clip(a, -1.0, 1.0)).tolist()
        return dict(zip(self.actuators, q))

    def to_action(self, commands: Mapping[str, float]) -> np.ndarray:
        """The action (float32) of commands (veh/s), the inverse of ``to_commands`` inside the limits."""
        q = np.array([commands[a] for a in self.actuators], dtype=float)
        return ((q - self.mid) / self.half).astype(np.float32)

    def to_dict(self) -> dict:
        return {"actuators": list(self.actuators), "low": self.low.tolist(), "high": self.high.tolist()}


def default_limits(q_star: float, low: float = 0.0, high: float = math.inf) -> tuple[float, float]:
    """A finite actuator range: (low, high) when high is finite, else (low, 2 q* - low), so that the action 0
    is q* (the open loop) for the default limits [0, inf)."""
    if math.isfinite(high):
        return float(low), float(high)
    return float(low), float(2.0 * q_star - low)


class PolicyController:
    """A controller applying policy(observation) -> action every control period. equilibrium: (rho*, v*)
    of the normalisation; scaling: the ``ActionScaling`` of its actuators; sensing: "full" or "boundary"."""

    def __init__(self, policy: Callable[[np.ndarray], np.ndarray], equilibrium: tuple[float, float],
                 scaling: ActionScaling, sensing: str = "full", name: str = "policy"):
        check_sensing(sensing)
        self.policy, self.scaling, self.sensing, self.name = policy, scaling, sensing, name
        self.rho_star, self.v_star = float(equilibrium[0]), float(equilibrium[1])
        self.actuators = scaling.actuators

    def command(self, t: float, m: Measurement):
        a = self.policy(observe(m, self.rho_star, self.v_star, self.sensing))
        c = self.scaling.to_commands(a)
        return c["outlet"] if self.actuators == ("outlet",) else c

    def reset(self) -> None:
        pass


def _read_checkpoint(path: Path) -> dict:
    import torch  # lazy: torch (1.5 s import) only when a learned policy is loaded  # noqa: PLC0415

    if not path.is_file():
        raise FileNotFoundError(f"policy weights {path} are missing (train them with `cosim train ppo-arz|ppo-sumo --install`)")
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001  (truncated, corrupted or not a torch file)
        kind = "not a torch file" if not zipfile.is_zipfile(path) else "a truncated or corrupted torch file"
        raise ValueError(f"{path}: not a readable policy checkpoint ({kind}; {type(e).__name__}); use one written "
                         "by `cosim train ppo-arz|ppo-sumo`") from None
    if not isinstance(ck, dict) or ck.get("kind") != POLICY_KIND:
        got = ck.get("kind") if isinstance(ck, dict) else type(ck).__name__
        raise ValueError(f"{path}: a checkpoint of kind {got!r}, not a policy ({POLICY_KIND!r})")
    if ck.get("format_version") != POLICY_FORMAT:
        raise ValueError(f"{path}: policy format {ck.get('format_version')!r}, this code reads {POLICY_FORMAT}")
    return ck


def load_policy(path: str | Path, family: str | None = None) -> tuple[Callable[[np.ndarray], np.ndarray], dict]:
    """(policy callable, checkpoint info) of a policy checkpoint: the deterministic action of the trained
    actor (the Gaussian's mean, clipped to [-1, 1]). family: "pde" or "sumo", the plants the policy was
    trained on; a checkpoint of the other family is refused."""
    import torch  # lazy: torch (1.5 s import) only when a learned policy is loaded  # noqa: PLC0415

    path = Path(path)
    ck = _read_checkpoint(path)
    if family is not None and ck.get("family") != family:
        raise ValueError(f"{path}: a policy trained on the {ck.get('family')!r} plants, not on {family!r}")
    net = actor_network(int(ck["obs_dim"]), int(ck["act_dim"]), tuple(ck["net_arch"]))
    try:
        net.load_state_dict(ck["actor"])
    except (RuntimeError, KeyError) as e:
        raise ValueError(f"{path}: its weights do not fit the network it names ({type(e).__name__})") from None
    net.eval()
    torch.set_num_threads(1)

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            a = net(torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1))
        return np.clip(a.numpy().reshape(-1), -1.0, 1.0)

    return policy, {k: v for k, v in ck.items() if k != "actor"}


def actor_network(obs_dim: int, act_dim: int, net_arch: tuple[int, ...]):
    """The deterministic actor of an SB3 ``MlpPolicy``: its policy network (tanh hidden layers, keys ``0.*``)
    then its action (mean) layer (keys ``1.*``)."""
    import torch  # lazy: torch (1.5 s import) only when a learned policy is loaded  # noqa: PLC0415

    layers, n = [], obs_dim
    for width in net_arch:
        layers += [torch.nn.Linear(n, width), torch.nn.Tanh()]
        n = width
    return torch.nn.Sequential(torch.nn.Sequential(*layers), torch.nn.Linear(n, act_dim))
