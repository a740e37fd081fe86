import json
import subprocess
import sys

import numpy as np
import pytest

from cosim.cli import main
from cosim.scenarios import get_scenario
from cosim.simulate import Result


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
    assert rows["backstepping"]["mse_rho"] == 0.0
    assert rows["backstepping-numerical"]["mse_rho"] < 1e-12
    assert rows["open-loop"]["mse_rho"] > 1e-4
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
    (["pde", "--nx", "3"], "nx must be"),
])
def test_bad_input_clear_errors(capsys, argv, msg):
    rc, _, err = run_cli(capsys, *argv, "--T", "20")
    assert rc == 2 and msg in err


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
    p.write_text(json.dumps({"fd": fd.to_dict(), "equilibrium": None}))
    with pytest.raises(ValueError, match="rho_star"):
        get_scenario(str(p))


def test_console_script_entry_point():
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "kernels", "--method", "closed-form", "--n", "20", "--json"],
                       capture_output=True, text=True, check=True)
    assert json.loads(r.stdout)["max_abs_err"] == 0.0


def test_bench_runner_quick():
    from bench.runner import run_bench

    rep = run_bench(quick=True)
    assert set(rep["kernel_solve_s"]) == {"50", "100", "200"}
    assert rep["closed_loop_300s"]["nonlinear_nx100"]["steps"] > 1000
    assert all(v > 0 for v in rep["controller_step_s"].values())
    sumo = rep["sumo"]
    if "error" not in sumo:  # SUMO installed: both times of the ratio come from this run
        for k in ("wall_s", "sumo_alone_s", "closed_loop_cpu_s", "sumo_alone_cpu_s", "sumo_alone_fixed_signal_s"):
            assert sumo[k] > 0, k
        assert sumo["closed_loop_over_sumo_alone"] == pytest.approx(sumo["wall_s"] / sumo["sumo_alone_s"])
        assert sumo["vehicles"] == "sensed"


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
