"""bench/command_activity.py (docs/results.md): a controller's command activity against its effect, per
seed, on synthetic runs with known numbers."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from cosim.loop import Result

ROOT = Path(__file__).resolve().parents[1]


def _run(out: Path, name: str, seed: int, q_cmd: np.ndarray, slow_cells: int) -> None:
    t = np.arange(q_cmd.size + 1) * 30.0
    x = (np.arange(10) + 0.5) * 100.0
    v = np.full((t.size, x.size), 60.0 / 3.6)
    v[:, :slow_cells] = 10.0 / 3.6  # below 20 km/h
    rho = np.full_like(v, 0.1)
    r = Result({}, name, t, x, rho, v, q_cmd, q_cmd.copy(), None)
    d = out / "runs" / f"{name}_seed{seed}"
    d.mkdir(parents=True)
    r.save(d / "sumo_result")


def test_offsets_activity_changes_and_the_worst_seed(tmp_path):
    for seed, added, offset in ((1, 1, 0.0), (2, 4, -0.1)):  # the law adds 1 slow cell of 10 on seed 1, 4 on seed 2
        _run(tmp_path, "open-loop", seed, np.full(6, 1.75), 2)
        _run(tmp_path, "law", seed, np.array([1.65, 1.85] * 3) + offset, 2 + added)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "command_activity.py"), str(tmp_path), "--controllers",
                        "law", "--json"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)["law"]
    assert s["seeds"] == 2 and s["seeds_slower"] == 2
    assert np.isclose(s["command_offset_mean"], -0.05) and np.isclose(s["command_std_mean"], 0.1)
    assert np.isclose(s["slow_change_mean"], 0.25)  # +0.1 and +0.4
    assert s["worst"]["seed"] == 2 and np.isclose(s["worst"]["fixed_rate_slow"], 0.2)
