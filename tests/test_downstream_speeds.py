"""bench/downstream_speeds.py (docs/results.md): the downstream speed std split into the mean speed's spread
along the stretch and the speeds' variation in time, on a synthetic field with known numbers."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from cosim.loop import Result

ROOT = Path(__file__).resolve().parents[1]


def test_profile_and_temporal_parts_of_the_downstream_speed_std(tmp_path):
    t = np.arange(200) * 10.0
    x = (np.arange(40) + 0.5) * 25.0
    profile = np.where(x >= 750.0, 12.0 - 4.0 * (x - 750.0) / 250.0, 8.0)  # m/s: faster out of the zone, then slower
    wiggle = np.where(np.arange(t.size) % 2 == 0, 1.0, -1.0)[:, None]  # +-1 m/s in time at every cell
    ramp = np.where(np.arange(t.size) < 100, 0.0, 3.0)[:, None]  # the stretch 3 m/s faster in the second half
    v = profile[None, :] + wiggle + ramp * (x >= 750.0)[None, :]
    r = Result({}, "law", t, x, np.full_like(v, 0.05), v, np.zeros(199), np.zeros(199), None)
    d = tmp_path / "runs" / "law_seed1"
    d.mkdir(parents=True)
    r.save(d / "sumo_result")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, str(ROOT / "bench" / "downstream_speeds.py"), str(tmp_path), "--controllers", "law"]
    p = subprocess.run([*cmd, "--from-m", "750", "--json"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    f = json.loads(p.stdout)["law"]
    stretch = profile[x >= 750.0]
    assert np.isclose(f["profile_std"], np.std(stretch))
    assert np.isclose(f["temporal_std"], np.std(wiggle[:, 0] + ramp[:, 0]))
    assert np.isclose(f["total_std"], np.std(v[:, x >= 750.0]))
    assert np.allclose(f["profile_kmh"], [(stretch[0] + 1.5) * 3.6, (stretch[-1] + 1.5) * 3.6]) and f["seeds"] == 1
    # first and last third (66 samples each): the mean 3 m/s apart, each third's std without the step
    assert np.allclose(f["thirds_kmh"]["mean"], [np.mean(stretch) * 3.6, (np.mean(stretch) + 3.0) * 3.6])
    assert np.allclose(f["thirds_kmh"]["std"], np.hypot(np.std(stretch), 1.0) * 3.6)
    p = subprocess.run([*cmd, "--from-m", "2000"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=120)
    assert p.returncode == 2 and "--from-m 2000" in p.stderr and len(p.stderr.strip().splitlines()) == 1
