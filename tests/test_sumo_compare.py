"""The controllers in closed loop with SUMO through the CLI layer (short horizons)."""

import json

import pytest

from cosim.cli import main
from cosim.sumo_compare import compare, format_table, write_report
from models.fd import Greenshields

pytestmark = pytest.mark.slow


@pytest.fixture()
def calibration(tmp_path):
    # a design model for the segment (Greenshields with lambda1 = 3.3, lambda2 = 2.8 m/s at q* = 0.75 veh/s)
    fd = Greenshields(9.4, 0.355)
    p = tmp_path / "cal.json"
    p.write_text(json.dumps({"format_version": 1, "fd": fd.to_dict(),
                             "equilibrium": {"rho_star": 0.355 * 6.1 / 9.4, "tau": 60.0, "L": 1000.0}}))
    return str(p)


def test_compare_two_controllers_resumes(tmp_path, calibration):
    out = tmp_path / "cmp"
    rep = compare(["open-loop", "backstepping"], [1], out, T=90.0, dt=30.0, workers=2, calibration=calibration,
                  progress=False)
    assert not rep["errors"]
    rows = {r["controller"]: r for r in rep["table"]}
    assert set(rows) == {"open-loop", "backstepping"}
    for r in rows.values():
        assert r["runs"] == 1 and r["throughput_veh_h"]["mean"] > 1000 and r["rtf"]["mean"] > 1
    assert "| open-loop | 1 |" in format_table(rep)
    report = write_report(rep, out)
    assert report.read_text().count(".png") >= 2
    first = (out / "runs" / "open-loop_seed1" / "case.json").stat().st_mtime_ns
    rep2 = compare(["open-loop", "backstepping"], [1], out, T=90.0, dt=30.0, workers=2, calibration=calibration,
                   progress=False)
    assert (out / "runs" / "open-loop_seed1" / "case.json").stat().st_mtime_ns == first  # reused
    assert rep2["table"] == rep["table"]


def test_sumo_cli_one_run_and_bad_names(tmp_path, calibration, capsys):
    rc = main(["sumo", "--controller", "pi", "--duration", "60", "--seed", "2", "--calibration", calibration,
               "--json", "--out", str(tmp_path / "one")])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["controller"] == "pi" and d["seed"] == 2 and (tmp_path / "one" / "report.md").exists()
    rc = main(["sumo", "--controller", "mpc", "--duration", "60", "--calibration", calibration])
    assert rc == 2 and "unknown controller 'mpc'" in capsys.readouterr().err
    rc = main(["sumo-compare", "--seeds", "5-1", "--calibration", calibration])
    assert rc == 2 and "--seeds" in capsys.readouterr().err
    rc = main(["sumo", "--duration", "60", "--calibration", str(tmp_path / "missing.json")])
    assert rc == 2 and "missing" in capsys.readouterr().err


def test_study_runs_on_the_sumo_plant(tmp_path):
    from cosim.study import ResultStore, StudyError, load_study, run_study

    text = """
[study]
name = "sumo-tiny"
horizon = 60.0
[defaults]
scenarios = ["sumo-ngsim"]
ics = ["stop-and-go"]
plants = ["sumo"]
controllers = ["backstepping"]
[[sweep]]
name = "seeds"
seed = [1]
"""
    p = tmp_path / "s.toml"
    p.write_text(text)
    res = run_study(load_study(str(p)), tmp_path / "out", workers=1, progress=False)
    df = ResultStore(tmp_path / "out").load()
    assert res["failed"] == 0 and len(df) == 1, df.get("error")
    row = df.iloc[0]
    assert row["status"] == "ok" and row["throughput_veh_h"] > 1000 and row["speed_std_kmh"] > 0
    p.write_text(text.replace('seed = [1]', 'seed = [1]\ntau_factor = [2.0]'))
    with pytest.raises(StudyError, match="not available on the SUMO plant"):
        load_study(str(p))
