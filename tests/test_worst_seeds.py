"""bench/worst_seeds.py and bench/paired_between.py (docs/results.md): the seeds a controller makes worse,
split by stretch, the figures that go with the change, and two controllers paired against each other, on
synthetic case files with known numbers."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _case(out: Path, name: str, seed: int, waves: float, slow: float, ramp_flow: float) -> None:
    d = out / "runs" / f"{name}_seed{seed}"
    d.mkdir(parents=True)
    c = {"waves_per_cell": waves, "slow_share": slow, "inlet_waves_per_cell": waves / 2, "downstream_waves_per_cell": waves,
         "inlet_slow_share": slow / 2, "downstream_slow_share": slow, "ramp_flow_veh_h": ramp_flow,
         "ramp_queue_mean": 5.0, "throughput_veh_h": 6000.0 + seed}
    (d / "case.json").write_text(json.dumps(c))


def test_worse_seeds_their_stretches_and_the_correlation_with_the_ramp_flow(tmp_path):
    for seed, ratio, flow in ((1, 0.5, 250.0), (2, 0.8, 280.0), (3, 1.3, 320.0), (4, 0.6, 260.0)):
        _case(tmp_path, "open-loop", seed, 2.0, 0.1, 360.0)
        _case(tmp_path, "law", seed, 2.0 * ratio, 0.1 * ratio, flow)
    _case(tmp_path, "law", 5, 1.0, 0.05, 300.0)  # no fixed-rate run for seed 5: left out
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, str(ROOT / "bench" / "worst_seeds.py"), str(tmp_path), "--controller", "law"]
    p = subprocess.run([*cmd, "--json"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["seeds"] == 4
    w = r["waves_per_cell"]
    assert np.isclose(w["mean_change_pct"], (-50 - 20 + 30 - 40) / 4)
    assert [x["seed"] for x in w["worse"]] == [3] and np.isclose(w["worse"][0]["change_pct"], 30.0)
    assert w["worse"][0]["downstream"] == [2.0, 2.6] and w["worse"][0]["inlet"] == [1.0, 1.3]
    flows, rel = np.array([250.0, 280.0, 320.0, 260.0]), np.array([-50.0, -20.0, 30.0, -40.0])
    assert np.isclose(w["correlation_with_change"]["controller ramp_flow_veh_h"], np.corrcoef(flows, rel)[0, 1])
    assert w["correlation_with_change"]["controller ramp_queue_mean"] is None  # constant: no correlation
    assert np.allclose(w["means_fixed_rate_controller"]["downstream_waves_per_cell"], [2.0, 2.0 * 3.2 / 4])
    p = subprocess.run([*cmd[:3], "--controller", "other"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1


def test_two_controllers_paired_against_each_other(tmp_path):
    for seed, ratio in ((1, 0.5), (2, 1.0), (3, 1.5)):
        _case(tmp_path, "static", seed, 2.0, 0.1, 300.0)
        _case(tmp_path, "law", seed, 2.0 * ratio, 0.1, 300.0)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, str(ROOT / "bench" / "paired_between.py"), str(tmp_path), "--controller", "law"]
    p = subprocess.run([*cmd, "--baseline", "static", "--json"], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    w = json.loads(p.stdout)["paired"]["law"]["waves_per_cell"]
    assert np.isclose(w["mean_diff_pct"], 0.0) and w["n"] == 3 and w["tail"]["worse"] == 1
    assert json.loads(p.stdout)["paired"]["law"]["slow_share"]["mean_diff_pct"] == 0.0
    _case(tmp_path, "static", 4, 2.0, 0.1, 300.0)  # a seed the law did not run: not paired, refused in one line
    p = subprocess.run([*cmd, "--baseline", "static"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
