"""The gymnasium environments (cosim.envs): the checker, seeded reproducibility, action scaling, the
horizon, vectorised SUMO envs, and the learned controllers ppo-arz / ppo-sumo of the registry."""

from __future__ import annotations

import json
import math
import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cosim.envs  # noqa: F401  (registers the ids)
from cosim import metrics
from cosim.controllers import REGISTRY, make_controller
from cosim.envs.core import ARZEnv
from cosim.envs.rewards import REWARDS
from cosim.scenarios import get_scenario
from cosim.simulate import simulate
from models.arz import ARZState
from models.rl import ActionScaling, load_policy
from models.operators.shipped import WEIGHTS_DIR

ROOT = Path(__file__).resolve().parents[1]


def _in_child(code: str, timeout: float = 300.0) -> dict:
    """Run code in a fresh interpreter (libsumo: one simulation per process); it prints one JSON line."""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("env_id,kw", [("cosim/ARZ-v0", {}), ("cosim/ARZ-linear-v0", {}),
                                       ("cosim/ARZ-v0", {"sensing": "boundary", "reward": "stop_and_go"}),
                                       ("cosim/ARZ-v0", {"actuators": ("outlet", "inlet"), "horizon": 30.0})])
def test_check_env_passes_on_the_pde_envs(env_id, kw):
    env = gym.make(env_id, scenario="paper-nominal", **kw)
    check_env(env.unwrapped, skip_render_check=True)
    n = 2 * 100 if kw.get("sensing", "full") == "full" else 4
    assert env.observation_space.shape == (n,) and env.action_space.shape == (len(kw.get("actuators", "o")),)
    assert np.all(env.observation_space.low == -1.0) and np.all(env.action_space.high == 1.0)


def _episode(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, te, tr, info = env.step(a)
        out += [obs, np.array([r])]
        if te or tr:
            break
    return np.concatenate(out)


def test_a_seeded_pde_episode_reproduces_bit_for_bit():
    rng = np.random.default_rng(5)
    actions = rng.uniform(-0.3, 0.3, (300, 1)).astype(np.float32)
    kw = dict(scenario=("paper-nominal", "demand-high"), ic=("stop-and-go", "low-frequency", "linear"))
    a = _episode(ARZEnv(**kw), 11, actions)
    b = _episode(ARZEnv(**kw), 11, actions)
    assert np.array_equal(a, b)
    e = ARZEnv(**kw)
    picks = set()
    for s in range(12):
        e.reset(seed=s)
        picks.add((e.sc.name, e.sc.ic.kind))
    assert len(picks) > 2  # the seed draws the scenario and the initial condition


def test_the_env_loop_is_the_closed_loop_of_the_open_loop_controller():
    """Action 0 is q* (the open loop) on the default limits; the episode equals simulate() of open-loop."""
    sc = get_scenario("paper-nominal", T=30.0)
    env = ARZEnv("paper-nominal", horizon=30.0)
    env.reset(seed=0)
    rewards, info = [], {}
    truncated = False
    while not truncated:
        _, r, te, truncated, info = env.step(np.zeros(1, np.float32))
        assert not te
        rewards.append(r)
    assert len(rewards) == env.n == int(round(30.0 / env.dt))
    ref = simulate(sc, make_controller("open-loop", sc), compiled=False)
    res = env.result()
    assert np.array_equal(res.rho, ref.rho) and np.array_equal(res.v, ref.v)
    assert info["summary"]["rel_norm_final"] == pytest.approx(float(ref.rel_norm[-1]), rel=0, abs=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))


@pytest.mark.parametrize("kw", [{"horizon": 50.0}, {"control_period": 1.0, "sensing": "boundary"},
                                {"scenario": "demand-high", "ic": "low-frequency", "control_period": 2.0}])
def test_the_compiled_env_step_gives_the_numbers_of_the_plant_step(kw):
    """ARZEnv's compiled step (the plant's period, the observation and the l2 reward in one call) against
    PlantEnv.step through PDEPlant.step: the same observations and fields to the bit, the same rewards."""
    rng = np.random.default_rng(3)
    actions = rng.uniform(-0.4, 0.4, (400, 1)).astype(np.float32)
    actions[::37] = 1.3  # beyond [-1, 1] now and then: clipped alike
    fast, slow = ARZEnv(**kw), ARZEnv(**kw)
    fast.reset(seed=0)
    slow.reset(seed=0)
    assert fast._fast is not None
    slow._fast = None
    for a in actions:
        of, rf, tf, trf, inf = fast.step(a)
        os_, rs, ts, trs, ins = slow.step(a)
        assert np.array_equal(of, os_) and (tf, trf) == (ts, trs)
        assert rf == pytest.approx(rs, rel=1e-13) and inf["commands"] == ins["commands"]
        assert inf["achieved"] == ins["achieved"] and inf["l2_rho"] == pytest.approx(ins["l2_rho"], rel=1e-13)
        if trf:
            break
    assert trf  # the whole episode
    a, b = fast.result(), slow.result()
    assert np.array_equal(a.rho, b.rho) and np.array_equal(a.v, b.v) and np.array_equal(a.t, b.t)
    assert np.array_equal(a.q_out, b.q_out) and fast.plant.state.queue == slow.plant.state.queue


def test_the_compiled_step_keeps_the_plant_state_and_a_state_set_between_steps():
    """After compiled steps env.plant.state is the ARZState the plant's own step makes (field for field);
    a state set on the plant between steps is the one the next step starts from (its speeds recomputed)."""
    kw = {"horizon": 60.0, "control_period": 3.0}  # substeps planned from the state's largest speed
    fast, slow = ARZEnv(**kw), ARZEnv(**kw)
    fast.reset(seed=0)
    slow.reset(seed=0)
    slow._fast = None
    a = np.full(1, 0.05, np.float32)
    for k in range(fast.n):
        if k == 5:  # a free-flowing state (faster characteristics: more substeps) set on both plants
            s = slow.plant.state
            fast.plant.state = slow.plant.state = ARZState(s.t, np.full_like(s.rho, 0.5 * fast.equilibrium[0]),
                                                           np.zeros_like(s.y), s.q_out, False, s.q_in, 0.0)
        of, rf, *_ = fast.step(a)
        os_, rs, *_ = slow.step(a)
        assert np.array_equal(of, os_) and rf == pytest.approx(rs, rel=1e-13)
        sf, ss = fast.plant.state, slow.plant.state
        assert type(sf) is type(ss)
        assert (sf.t, sf.q_out, sf.saturated, sf.q_in, sf.queue) == (ss.t, ss.q_out, ss.saturated, ss.q_in, ss.queue)
        assert np.array_equal(sf.rho, ss.rho) and np.array_equal(sf.y, ss.y)


def test_the_episode_summary_is_computed_when_read_and_outlives_the_next_reset():
    """info["summary"] is the figures of the episode that ended, also when read after the next reset (a
    vectorised env resets at once); pickled as a plain dict."""
    env = ARZEnv(horizon=10.0)
    env.reset(seed=0)
    truncated, info = False, {}
    while not truncated:
        _, _, _, truncated, info = env.step(np.full(1, 0.3, np.float32))
    expected = {**metrics.summary(env.result(), env.sc.model.t_F), **metrics.traffic_indices(env.result())}
    lazy = info["summary"]
    env.reset(seed=0)
    env.step(np.full(1, -0.5, np.float32))
    got = dict(lazy)
    assert got.keys() == expected.keys() and got["ttt"] == expected["ttt"]
    assert got["rel_norm_final"] == expected["rel_norm_final"] and got["fuel"] == expected["fuel"]
    assert pickle.loads(pickle.dumps(lazy)) == got and type(pickle.loads(pickle.dumps(lazy))) is dict


def test_a_plant_failure_ends_the_compiled_env_episode_as_the_plant_step_does():
    fast, slow = ARZEnv(), ARZEnv()
    fast.reset(seed=0)
    slow.reset(seed=0)
    slow._fast = None
    for _ in range(400):  # no outflow: the jam at the outlet leaves the admissible set
        of, rf, tf, _, inf = fast.step(-np.ones(1, np.float32))
        os_, rs, ts, _, ins = slow.step(-np.ones(1, np.float32))
        assert np.array_equal(of, os_) and tf == ts
        if tf:
            break
    assert tf and inf["failure"] == ins["failure"] and rf == rs and inf["periods_left"] == ins["periods_left"]


def test_action_scaling_round_trips_to_the_actuator_limits():
    s = ActionScaling(("outlet", "inlet"), (0.5, 0.0), (1.5, 2.0))
    assert s.to_commands([-1, -1]) == {"outlet": 0.5, "inlet": 0.0}
    assert s.to_commands([1, 1]) == {"outlet": 1.5, "inlet": 2.0}
    assert s.to_commands([5, -7]) == {"outlet": 1.5, "inlet": 0.0}  # clipped to [-1, 1]
    a = np.array([0.25, -0.6], np.float32)
    assert np.allclose(s.to_action(s.to_commands(a)), a, atol=1e-7)
    env = ARZEnv("paper-nominal")
    env.reset(seed=0)
    q = env.sc.eq.q_star
    assert env.scaling.to_commands([-1.0]) == {"outlet": 0.0} and env.scaling.to_commands([1.0])["outlet"] == pytest.approx(2 * q)
    env = ARZEnv(get_scenario("paper-nominal").name, actuators=("outlet", "inlet"))
    env.reset(seed=0)
    assert env.scaling.actuators == ("outlet", "inlet")
    with pytest.raises(ValueError, match="unknown reward"):
        ARZEnv(reward="nope")
    with pytest.raises(ValueError, match="unknown sensing"):
        ARZEnv(sensing="half")
    with pytest.raises(ValueError, match="unknown scenario"):
        ARZEnv("nowhere")


def test_rewards_are_named_and_info_carries_the_metrics():
    assert set(REWARDS) >= {"l2", "stop_and_go"}
    env = ARZEnv("paper-nominal", reward="stop_and_go", horizon=5.0)
    env.reset(seed=0)
    _, r, _, _, info = env.step(np.zeros(1, np.float32))
    assert {"speed_std", "slow_share", "ttt_veh_s", "ttt_rel", "commands", "achieved", "t"} <= set(info)
    assert r == pytest.approx(-(info["speed_std"] / env.equilibrium[1] + info["slow_share"] + info["ttt_rel"] - 1))
    env = ARZEnv("paper-nominal", reward="l2", horizon=5.0)
    obs, _ = env.reset(seed=0)
    _, r, _, _, info = env.step(np.zeros(1, np.float32))
    assert r == pytest.approx(-(info["l2_rho"] + info["l2_v"])) and r < 0


SUMO_EPISODE = """
import json, numpy as np, gymnasium as gym
import cosim.envs
from gymnasium.utils.env_checker import check_env
env = gym.make("cosim/SUMO-ramp-v0", horizon=90.0).unwrapped  # check_env below on the same class, two actions
sums = []
for _ in range(2):
    env.reset(seed=4)
    for a in (-0.5, 0.5, 0.0):
        obs, r, te, tr, info = env.step(np.array([a], np.float32))
    sums.append(info["summary"])
env.close()
vsl = gym.make("cosim/SUMO-ramp-vsl-v0", horizon=60.0).unwrapped
check_env(vsl, skip_render_check=True)
vsl_actuators = list(vsl.scaling.actuators)
vsl.close()
s = sums[0]
a, b = (json.dumps(x, sort_keys=True, default=str) for x in sums)  # (NaN == NaN is False; their texts are equal)
print(json.dumps({"same": a == b, "differ": [k for k in sums[0] if str(sums[0][k]) != str(sums[1][k])], "truncated": bool(tr), "seed": s["sumo_seed"],
                  "ttt": s["ttt_seg_veh_h"], "obs": list(env.observation_space.shape),
                  "low": env.scaling.low.tolist(), "high": env.scaling.high.tolist(), "vsl": vsl_actuators}, default=str))
"""


@pytest.mark.slow
def test_sumo_envs_pass_check_env_and_a_seeded_episode_repeats_its_summary():
    """A seeded episode of cosim/SUMO-ramp-v0 repeats its summary; gymnasium's check_env on
    cosim/SUMO-ramp-vsl-v0, the same class (SumoEnv) with two actions (12 resets, each a SUMO warm-up of
    about 4 s: once is enough)."""
    from cosim.study.sumo_compare import plant_config

    d = _in_child(SUMO_EPISODE)
    assert d["same"], d["differ"]
    assert d["truncated"] and d["seed"] in range(1, 21) and d["ttt"] > 0
    config = plant_config()
    lo, hi = config.meter.outflow_range()
    assert d["obs"] == [2 * int(round(config.network.segment_length / config.sensing.dx))]
    assert d["low"] == [max(lo, 0.0)] and d["high"] == [hi]
    assert d["vsl"] == ["outlet", "inlet"]


SUMO_VECTOR = """
import json, numpy as np, gymnasium as gym
envs = gym.vector.AsyncVectorEnv([lambda: gym.make("cosim.envs:cosim/SUMO-ramp-v0", horizon=60.0)] * 2,
                                 context="spawn")
obs, info = envs.reset(seed=[1, 2])
rs = []
for _ in range(2):
    obs, r, te, tr, info = envs.step(np.zeros((2, 1), np.float32))
    rs.append(r.tolist())
envs.close()
print(json.dumps({"shape": list(obs.shape), "rewards": rs, "truncated": tr.tolist()}))
"""


@pytest.mark.slow
def test_two_sumo_envs_step_in_their_own_processes():
    d = _in_child(SUMO_VECTOR)
    assert d["shape"][0] == 2 and d["truncated"] == [True, True]
    assert all(math.isfinite(r) for row in d["rewards"] for r in row)


@pytest.mark.parametrize("name", ["ppo-arz", "ppo-sumo"])
def test_learned_controllers_load_and_command_within_the_limits(name):
    e = REGISTRY[name]
    if not e.available:
        pytest.skip(f"{name}: no shipped weights")
    if name == "ppo-arz":
        sc = get_scenario("paper-nominal", T=20.0)
        r = simulate(sc, make_controller(name, sc))
        assert r.controller == name and np.isfinite(r.rho).all()
        assert 0.0 <= r.q_cmd.min() and r.q_cmd.max() <= 2 * sc.eq.q_star + 1e-12
        return
    from cosim.study.sumo_compare import build_controller, design_scenario, plant_config

    design, config = design_scenario(), plant_config()
    lo, hi = config.meter.outflow_range()
    ctrl = build_controller(name, design, config)
    x = (np.arange(int(round(design.L / config.sensing.dx))) + 0.5) * config.sensing.dx
    eq = design.eq
    from models.measurement import Measurement

    for f in (0.8, 1.0, 1.2):
        m = Measurement(0.0, x, np.full(x.size, eq.rho_star * f), np.full(x.size, eq.v_star / f),
                        np.full(x.size, eq.q_star), eq.q_star)
        assert max(lo, 0.0) - 1e-12 <= ctrl.command(0.0, m) <= hi + 1e-12


def test_policy_weights_missing_or_of_another_kind_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing"):
        load_policy(tmp_path / "none.pt")
    with pytest.raises(ValueError, match="not a policy"):
        load_policy(WEIGHTS_DIR / "no_kernels.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="not a readable policy checkpoint"):
        load_policy(bad)
    arz = WEIGHTS_DIR / "ppo_arz.pt"
    if arz.exists():
        with pytest.raises(ValueError, match="trained on the 'pde' plants"):
            load_policy(arz, "sumo")


def test_cli_refuses_missing_policy_weights_in_one_line(monkeypatch, capsys):
    from cosim import controllers
    from cosim.cli import main

    monkeypatch.setattr(controllers, "WEIGHTS_DIR", Path("/nonexistent"))
    monkeypatch.setattr(controllers.ControllerEntry, "available", property(lambda self: self.weights is None))
    code = main(["pde", "--controller", "ppo-arz", "--T", "5"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "ppo-arz" in err[0]


def test_run_controller_scores_the_project_controllers_on_the_env_reward():
    from cosim.envs.core import run_controller

    sc = get_scenario("paper-nominal")
    scores = {n: run_controller(ARZEnv("paper-nominal", horizon=100.0), make_controller(n, sc))[0]
              for n in ("backstepping", "open-loop")}
    assert scores["backstepping"] > scores["open-loop"] and all(v < 0 for v in scores.values())


def test_ppo_training_is_seeded_resumes_and_writes_a_loadable_policy(tmp_path):
    import torch

    from cosim.envs.training import train

    kw = dict(seed=3, progress=False)
    a = train("ppo-arz", timesteps=2048, out=str(tmp_path / "a.pt"), **kw)
    b = train("ppo-arz", timesteps=2048, out=str(tmp_path / "b.pt"), **kw)
    wa, wb = (torch.load(tmp_path / f, weights_only=True)["actor"] for f in ("a.pt", "b.pt"))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)  # the same seed, the same policy
    assert a["timesteps"] == 2048 and Path(a["checkpoint"]).is_file()
    c = train("ppo-arz", timesteps=4096, out=str(tmp_path / "a.pt"), resume=True, **kw)
    assert c["timesteps"] == 4096 and c["wall_before_s"] > 0 and c["episodes"] >= a["episodes"]
    policy, info = load_policy(tmp_path / "a.pt", "pde")
    assert info["train"]["timesteps"] == 4096 and info["scaling"] == "scenario"
    act = policy(np.zeros(info["obs_dim"], np.float32))
    assert act.shape == (1,) and -1.0 <= act[0] <= 1.0
