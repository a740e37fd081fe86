"""The plans' time estimates come from run costs measured on this machine (cosim.costs)."""

import json
import multiprocessing

from cosim import costs
from cosim.cli import guard


def test_estimate_is_the_stated_default_until_runs_are_measured():
    est, basis = costs.estimate_sumo(2000.0)
    assert est == costs.DEFAULT_SUMO_START_S + 2000.0 * costs.DEFAULT_SUMO_S_PER_SIM_S
    assert basis.startswith("default")
    assert costs.estimate_pde()[0] == costs.DEFAULT_PDE_RUN_S


def test_estimate_follows_the_measured_runs():
    for wall in (8.0, 10.0, 30.0):  # 1000 simulated s each: median 10 ms per simulated s
        costs.record_sumo(1000.0, wall)
    costs.record_sumo(100.0, 50.0)  # a short run (a probe): not recorded
    est, basis = costs.estimate_sumo(2000.0)
    assert est == 20.0 and "median of the last 3 SUMO runs" in basis
    per_run, text = guard.sumo_run_s(600.0, 1400.0)
    assert per_run == 20.0 and "measured here" in text
    costs.record("pde", [0.5, 0.7, 0.6, float("nan"), -1.0])
    assert costs.estimate_pde() == (0.6, "measured here: median of the last 3 PDE runs")


def test_only_the_last_runs_count(monkeypatch):
    costs.record("pde", [100.0] * costs.KEEP)
    costs.record("pde", [1.0] * costs.KEEP)
    assert costs.estimate_pde()[0] == 1.0
    assert len(json.loads(costs.cost_file().read_text())["pde"]) == costs.KEEP


def test_an_unreadable_or_unwritable_cost_file_falls_back_to_the_default(tmp_path, monkeypatch):
    bad = tmp_path / "costs.json"
    bad.write_text("{not json")
    monkeypatch.setenv("COSIM_COSTS", str(bad))
    assert costs.estimate_pde()[0] == costs.DEFAULT_PDE_RUN_S
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    monkeypatch.setenv("COSIM_COSTS", str(ro / "sub" / "costs.json"))
    try:
        costs.record("pde", [1.0])  # no exception: a cache
    finally:
        ro.chmod(0o700)
    assert costs.estimate_pde()[0] == costs.DEFAULT_PDE_RUN_S


def _record_many(_):
    for _ in range(20):
        costs.record("pde", [1.0])


def test_concurrent_recorders_lose_nothing():
    with multiprocessing.get_context("spawn").Pool(4) as pool:  # the env var is inherited
        pool.map(_record_many, range(2))
    assert len(json.loads(costs.cost_file().read_text())["pde"]) == 40


def test_a_study_records_its_pde_runs_and_the_next_plan_uses_them(tmp_path, capsys):
    from conftest import study_toml  # noqa: PLC0415
    from cosim.cli import main  # noqa: PLC0415

    path = tmp_path / "costs.toml"
    path.write_text(study_toml("costs", 20.0, 40, "delay", "delay_s", [0.0, 1.0, 2.0]))
    assert main(["study", str(path), "--workers", "0", "--out", str(tmp_path / "a")]) == 0
    assert "default until 3 PDE runs are measured here" in capsys.readouterr().out
    assert len(json.loads(costs.cost_file().read_text())["pde"]) == 3
    assert main(["study", str(path), "--workers", "0", "--out", str(tmp_path / "b")]) == 0
    assert "measured here: median of the last 3 PDE runs" in capsys.readouterr().out


def test_a_sumo_run_records_its_cost_per_simulated_second():
    from cosim.sumo.runner import run_sumo  # noqa: PLC0415
    from cosim.study.sumo_compare import plant_config  # noqa: PLC0415
    from models.control import ConstantOutflow  # noqa: PLC0415

    config = plant_config()
    run_sumo(config, ConstantOutflow(config.q_warmup), T=20.0, dt=20.0, seed=1)
    (rate,) = json.loads(costs.cost_file().read_text())["sumo"]
    assert 0 < rate < 1.0  # wall s per simulated s: the warm-up and 20 s of control, start included


def test_a_sumo_plan_counts_only_the_runs_not_yet_in_out(capsys):
    from argparse import Namespace  # noqa: PLC0415

    from cosim.cli.sumo import _plan_sumo  # noqa: PLC0415

    args = Namespace(scheduler=None, workers=1, command="sumo-compare", calibration=None, scenario=None,
                     yes=False, json=False, dt=30.0)
    _plan_sumo(args, 8, 300.0)(3)
    out = capsys.readouterr().out
    assert "plan: 5 run(s)" in out and "3 of the 8 runs are already in --out and reused" in out
