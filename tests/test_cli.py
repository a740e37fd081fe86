import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main
from cosim.scenarios import get_scenario
from cosim.simulate import Result

from conftest import strict_json


def run_cli(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_pde_json_has_the_figures(capsys, tmp_path):
    rc, out, _ = run_cli(capsys, "pde", "--scenario", "paper-nominal", "--controller", "backstepping",
                         "--plant", "linear", "--T", "120", "--json", "--out", str(tmp_path))
    assert rc == 0
    d = json.loads(out)
    for k in ("convergence_time_s", "rel_norm_at", "t_F_s", "wall_s", "steps"):
        assert k in d
    assert set(d["rel_norm_at"]) == {"50", "75", "100"}
    assert d["t_F_s"] == pytest.approx(75.0)
    assert d["rel_norm_at"]["100"] < 1e-2
    pngs = list(tmp_path.glob("*.png"))
    assert len(pngs) == 3 and all(p.stat().st_size > 10_000 for p in pngs)
    r = Result.load(tmp_path / "paper-nominal_linear_backstepping")
    assert r.rho.shape == (d["steps"] + 1, 100) and np.isfinite(r.rho).all()


def test_compare_table_and_json(capsys, tmp_path):
    rc, out, _ = run_cli(capsys, "compare", "--scenario", "paper-nominal", "--controllers",
                         "backstepping,backstepping-numerical,open-loop", "--T", "100", "--json", "--out", str(tmp_path))
    assert rc == 0
    d = json.loads(out)
    rows = {r["controller"]: r for r in d["rows"]}
    assert rows["backstepping"]["convergence_time_s"] <= d["t_F_s"] + 15.0  # the reference itself converges
    assert rows["backstepping-numerical"]["mse_rho"] < 1e-12
    # the open-loop row against its definition, recomputed from independent runs
    from cosim.controllers import make_controller
    from cosim.simulate import simulate

    sc = get_scenario("paper-nominal").with_(T=100.0)
    ref, ol = simulate(sc, make_controller("backstepping", sc)), simulate(sc, make_controller("open-loop", sc))
    mse = float(np.mean(((ol.rho - ref.rho) / sc.rho_star) ** 2))
    assert mse > 1e-4 and rows["open-loop"]["mse_rho"] == pytest.approx(mse, rel=1e-12)
    assert (tmp_path / "paper-nominal_nonlinear_compare.md").exists()
    rc, out, _ = run_cli(capsys, "compare", "--controllers", "backstepping,pi", "--T", "60")
    assert rc == 0 and "MSE_rho" in out and "pi" in out


def test_kernels_command(capsys, tmp_path):
    rc, out, _ = run_cli(capsys, "kernels", "--scenario", "paper-nominal", "--method", "numerical", "--n", "100",
                         "--json", "--out", str(tmp_path))
    d = json.loads(out)
    assert rc == 0 and d["max_rel_err"] <= 1e-4 and d["solve_s"] > 0
    assert list(tmp_path.glob("*.npz"))


@pytest.mark.parametrize("argv, msg", [
    (["pde", "--scenario", "nowhere"], "unknown scenario 'nowhere'"),
    (["pde", "--controller", "mpc"], "unknown controller 'mpc'"),
    (["pde", "--nx", "3"], "--nx 3: cells must be between 8 and 20000"),
    (["pde", "--nx", "100000"], "--nx 100000: cells must be between 8 and 20000"),
    (["pde", "--dt", "100"], "--dt 100 s: the control period must not exceed the horizon --T 20 s"),
    (["pde", "--dt", "inf"], "--dt inf: the control period must be a positive number of seconds"),
    (["pde", "--dt", "nan"], "--dt nan: the control period must be a positive number of seconds"),
    (["pde", "--dt", "-1"], "--dt -1: the control period must be a positive number of seconds"),
    (["pde", "--q-min", "3000", "--q-max", "2000"], "--q-min 3000 veh/h must be below --q-max 2000 veh/h"),
    (["pde", "--q-min", "-3"], "--q-min -3 veh/h: an outflow limit must be >= 0 veh/h"),
    (["pde", "--q-max", "1000"], "above the jam density rho_m = 160.0 veh/km"),
])
def test_bad_input_clear_errors(capsys, argv, msg):
    rc, out, err = run_cli(capsys, *argv, "--T", "20")
    assert rc == 2 and msg in err and "Traceback" not in err and out == ""


@pytest.mark.parametrize("T", ["0", "-5", "inf"])
def test_bad_horizon_refused(capsys, T):
    rc, out, err = run_cli(capsys, "pde", "--T", T)
    assert rc == 2 and f"--T {T}: the horizon must be a positive number of seconds" in err


def test_allocation_refused_up_front(capsys):
    rc, out, err = run_cli(capsys, "pde", "--T", "1e7")
    assert rc == 2 and "GiB of fields (limit 4 GiB)" in err and "--T" in err


def test_unreachable_equilibrium_warned_and_saturation_counted(capsys):
    rc, out, err = run_cli(capsys, "pde", "--q-max", "4000", "--T", "60", "--json")
    d = json.loads(out)
    assert rc == 0 and "q* = 4320 veh/h lies outside the actuator limits [0, 4000] veh/h" in err
    assert d["saturated_steps"] == d["steps"]  # the command is pinned at q_max every step
    rc, out, err = run_cli(capsys, "pde", "--q-max", "5000", "--T", "60", "--json")
    assert rc == 0 and "warning" not in err


def test_free_flow_scenario_refused():
    with pytest.raises(ValueError, match="free flow"):
        get_scenario("paper-nominal", rho_star=0.05)


def test_calibration_json_scenario(tmp_path):
    from models.fd import ThreeParameter

    fd = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
    p = tmp_path / "cal.json"
    p.write_text(json.dumps({"format_version": 1, "fd": fd.to_dict(), "equilibrium": {"rho_star": 0.32}}))
    sc = get_scenario(str(p))
    assert sc.model.lambda2 == pytest.approx(3.51, abs=0.01)
    p.write_text(json.dumps({"format_version": 1, "fd": fd.to_dict(), "equilibrium": None}))
    with pytest.raises(ValueError, match="rho_star"):
        get_scenario(str(p))


@pytest.mark.parametrize("change, msg", [
    ({"format_version": 99}, "format_version 99 is not supported"),
    ({"format_version": None}, "format_version None is not supported"),
    ({"equilibrium": {"rho_star": 0.32, "tau": 0}}, "equilibrium.tau = 0 must be a positive number (s)"),
    ({"equilibrium": {"rho_star": 0.32, "L": 0}}, "equilibrium.L = 0 must be a positive number (m)"),
    ({"equilibrium": {"rho_star": 0.32, "tau": "sixty"}}, "equilibrium.tau = 'sixty'"),
    ({"equilibrium": {"rho_star": 0.32, "L": -500}}, "equilibrium.L = -500"),
])
def test_calibration_json_bad_entries_refused(tmp_path, capsys, change, msg):
    from models.fd import ThreeParameter

    fd = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
    d = {"format_version": 1, "fd": fd.to_dict(), "equilibrium": {"rho_star": 0.32}}
    d.update(change)
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=re.escape(msg)):
        get_scenario(str(p))
    rc, out, err = run_cli(capsys, "pde", "--scenario", str(p), "--T", "10")
    assert rc == 2 and msg in err and out == "" and "Traceback" not in err
    d = {"format_version": 1, "fd": fd.to_dict(), "equilibrium": {"rho_star": 0.32, "tau": 45, "L": 700}}
    p.write_text(json.dumps(d))
    sc = get_scenario(str(p))
    assert (sc.tau, sc.L) == (45.0, 700.0)


def test_console_script_entry_point():
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "kernels", "--method", "closed-form", "--n", "20", "--json"],
                       capture_output=True, text=True, check=True)
    assert json.loads(r.stdout)["max_abs_err"] == 0.0


def test_bench_runner_quick(tmp_path):
    """`cosim bench --quick --json`: one strict JSON object on stdout and in OUT/bench.json (the --json form
    of tests/test_json_output.py), with every entry measured in this run."""
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "bench", "--quick", "--json", "--out", str(tmp_path / "o")],
                       cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(root)}, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    rep = strict_json(r.stdout)
    assert rep == strict_json((tmp_path / "o" / "bench.json").read_text())
    assert set(rep["kernel_solve_s"]) == {"50", "100", "200"}
    assert rep["closed_loop_300s"]["nonlinear_nx100"]["steps"] > 1000
    assert all(v > 0 for v in rep["controller_step_s"].values())
    env = rep["env_overhead"]
    for e in (env, env["period_1s"]):
        assert e["ratio"] == pytest.approx(e["env_step_s"] / e["plant_step_s"]) and e["episode_end_s"] > 0
        assert e["summary_read_s"] > 0
        assert e["ratio_within_episode"] == pytest.approx(e["env_step_within_episode_s"] / e["plant_step_s"])
    sumo = rep["sumo"]
    if "error" not in sumo:  # SUMO installed: both times of the ratio come from this run
        for k in ("wall_s", "sumo_alone_s", "closed_loop_cpu_s", "sumo_alone_cpu_s", "sumo_alone_fixed_signal_s"):
            assert sumo[k] > 0, k
        assert sumo["closed_loop_over_sumo_alone"] == pytest.approx(sumo["wall_s"] / sumo["sumo_alone_s"])
        assert sumo["vehicles"] == "sensed"
        plants = rep["sumo_plants"]  # --quick: one round
        assert plants["repeat"] == 1 and plants["scenarios"]["reference"] == "sumo-ngsim-i80"
        assert plants["default_over_reference_cpu"] == pytest.approx(plants["cpu_s"]["default"] / plants["cpu_s"]["reference"])


def test_user_supplied_initial_field(capsys, tmp_path):
    x = np.linspace(0, 500, 51)
    f = tmp_path / "ic.npz"
    np.savez(f, x=x, rho=0.12 * (1 + 0.05 * np.sin(np.pi * x / 500)), v=10 * (1 - 0.05 * np.sin(np.pi * x / 500)))
    rc, out, _ = run_cli(capsys, "pde", "--ic-file", str(f), "--T", "150", "--json")
    d = json.loads(out)
    assert rc == 0 and d["rel_norm_at"]["150"] < 1e-2 and d["wz_norm_rel_final"] < 1e-2
    np.savez(f, x=x, rho=x * 0)
    rc, _, err = run_cli(capsys, "pde", "--ic-file", str(f), "--T", "10")
    assert rc == 2 and "missing array(s) v" in err


@pytest.mark.parametrize("argv", [["pde", "--T", "5"], ["compare", "--T", "5"], ["kernels"],
                                  ["study", "paper"], ["calibrate", "data/ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"],
                                  ["sumo", "--duration", "60"], ["sumo-compare"], ["sumo-calibrate"], ["main"]])
def test_out_that_is_a_file_or_unwritable_refused_before_work(capsys, tmp_path, argv):
    f = tmp_path / "a_file"
    f.write_text("x")
    rc, out, err = run_cli(capsys, *argv, "--out", str(f))
    assert rc == 2 and f"--out {f}: exists and is not a directory" in err and "Traceback" not in err
    rc, out, err = run_cli(capsys, *argv, "--out", "/proc/cosim-out")
    assert rc == 2 and "--out /proc/cosim-out: cannot write there" in err
    rc, out, err = run_cli(capsys, *argv, "--out", str(f / "sub"))
    assert rc == 2 and "cannot write there" in err


def test_ic_file_unreadable_inputs_refused(capsys, tmp_path):
    good = tmp_path / "ic.npz"
    x = np.linspace(0, 500, 51)
    np.savez(good, x=x, rho=0.12 + 0 * x, v=10 + 0 * x)
    trunc = tmp_path / "trunc.npz"
    trunc.write_bytes(good.read_bytes()[:200])
    rand = tmp_path / "rand.npz"
    rand.write_bytes(np.random.default_rng(0).bytes(3000))
    high = tmp_path / "high.npz"
    np.savez(high, x=x, rho=0.12 * (1 + 0.4 * np.sin(np.pi * x / 500)), v=10 + 0 * x)
    for path, msg in ((trunc, "not a readable .npz file, truncated or corrupt"),
                      (rand, "not an .npz file"), (tmp_path, "is a directory"),
                      (tmp_path / "none.npz", "no such file"),
                      (high, "above the jam density rho_m = 160.0 veh/km")):
        rc, out, err = run_cli(capsys, "pde", "--ic-file", str(path), "--T", "10")
        assert rc == 2 and msg in err and "allow_pickle" not in err and "Traceback" not in err, err


def test_initial_condition_above_jam_density_refused():
    from cosim.scenarios import InitialCondition

    sc = get_scenario("paper-nominal")
    sc.with_(ic=InitialCondition("stop-and-go", 0.1))  # 0.1 fits under rho_m
    with pytest.raises(ValueError, match=r"amplitude 0.2\) reaches 180.0 veh/km .* above the jam density"):
        sc.with_(ic=InitialCondition("stop-and-go", 0.2))
    get_scenario("paper-nominal", plant="linear").with_(ic=InitialCondition("stop-and-go", 0.2))  # linear: deviations only


def test_compare_default_set_skips_what_does_not_apply(capsys):
    rc, out, err = run_cli(capsys, "compare", "--scenario", "demand-high", "--T", "20", "--json")
    d = json.loads(out)
    assert rc == 0
    skipped = {s["controller"] for s in d["skipped"]}
    assert "pinn-kernels" in skipped and "backstepping" not in skipped
    ran = {r["controller"] for r in d["rows"]}
    assert {"backstepping", "no-kernels", "open-loop"} <= ran and not ran & skipped
    rc, out, err = run_cli(capsys, "compare", "--scenario", "demand-high", "--T", "20", "--controllers", "pinn-kernels")
    assert rc == 2 and "PINN was fitted for" in err  # named explicitly: refused, not skipped


def test_list_names_every_controller_scenario_and_plant(capsys):
    from cosim.controllers import controller_names
    from cosim.scenarios import scenario_names

    rc, out, _ = run_cli(capsys, "list", "--json")
    d = json.loads(out)
    assert rc == 0 and [c["name"] for c in d["controllers"]] == controller_names()
    assert [p["name"] for p in d["pde_scenarios"]] == scenario_names()
    assert {"sumo-strong-waves", "sumo-ngsim"} <= {s["name"] for s in d["sumo_scenarios"]}
    assert sum(s["default"] for s in d["sumo_scenarios"]) == 1 and d["plants"] == ["nonlinear", "linear", "sumo"]
    two = next(c for c in d["controllers"] if c["name"] == "two-sided-backstepping")
    assert two["actuators"] == ["inlet", "outlet"] and "sumo" in two["plants"]  # with a VSL zone
    rc, out, _ = run_cli(capsys, "list")
    assert rc == 0 and "sumo-strong-waves" in out and "(default)" in out


@pytest.mark.parametrize("argv", [["sumo", "--controller", "vsl-backstepping", "--duration", "60"],
                                  ["sumo-compare", "--controllers", "open-loop,two-sided-backstepping", "--seeds", "1-2"]])
def test_inlet_controllers_refused_on_sumo_without_a_vsl_zone_before_any_run(capsys, tmp_path, argv):
    rc, out, err = run_cli(capsys, *argv, "--out", str(tmp_path / "o"))
    assert rc == 2 and "the inlet" in err and "no VSL zone" in err and "sumo-ngsim-idm-hier-vsl" in err
    assert len(err.strip().splitlines()) == 1
    assert not list((tmp_path / "o").glob("runs/*/case.json"))


def test_training_and_calibration_write_to_out_unless_install(tmp_path, monkeypatch, capsys):
    """The shipped weights and calibrations change only with --install."""
    import argparse

    from cosim.cli import main
    from cosim.operators.training import TRAIN_OUT, WEIGHTS_DIR, output_path

    ns = argparse.Namespace
    assert output_path(ns(out=None, install=False), "no_kernels.pt") == TRAIN_OUT / "no_kernels.pt"
    assert output_path(ns(out=None, install=True), "no_kernels.pt") == WEIGHTS_DIR / "no_kernels.pt"
    assert output_path(ns(out="x/y.pt", install=False), "no_kernels.pt") == Path("x/y.pt")
    for argv in (["train", "evaluate", "--install", "--out", str(tmp_path / "e.json")],
                 ["sumo-calibrate", "--install", "--out", str(tmp_path)]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--install" in err[0] and "--out" in err[0], err
        assert "Traceback" not in err[0]
    assert not any(tmp_path.iterdir())
