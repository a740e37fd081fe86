"""The controllers in closed loop with SUMO through the CLI layer (short horizons)."""

import json
import math

import pytest

from cosim.cli import main
from cosim.study.sumo_compare import compare, format_table, write_report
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


def test_compare_two_controllers_paired_and_resumes(tmp_path, calibration):
    from cosim.study.paired import paired_table
    from cosim.study.sumo_compare import PAIRED_METRICS

    out = tmp_path / "cmp"
    rep = compare(["open-loop", "backstepping"], [1, 2], out, T=90.0, dt=30.0, workers=2, calibration=calibration,
                  progress=False)
    assert not rep["errors"] and not rep["interrupted"] and rep["ran"] == 4
    rows = {r["controller"]: r for r in rep["table"]}
    assert set(rows) == {"open-loop", "backstepping"}
    for r in rows.values():
        assert r["runs"] == 2 and r["throughput_veh_h"]["mean"] > 1000 and r["rtf"]["mean"] > 1
        assert 0.0 <= r["slow_share"]["mean"] <= 1.0 and r["inlet_speed_std"]["mean"] > 0
    assert "| open-loop | 2 |" in format_table(rep)
    # paired against the fixed-rate meter on the common seeds, recomputed here from the cases on disk
    assert rep["paired_seeds"] == [1, 2] and set(rep["paired"]) == {"backstepping"}
    cases = [json.loads((out / "runs" / f"{c}_seed{s}" / "case.json").read_text())
             for c in ("open-loop", "backstepping") for s in (1, 2)]
    again = paired_table(cases, ["open-loop", "backstepping"], metrics=PAIRED_METRICS)
    for k in ("speed_std", "waves_per_cell", "ttt_net_veh_h", "throughput_veh_h", "fuel_net_g", "inlet_slow_share"):
        a, b = rep["paired"]["backstepping"][k]["mean_diff_pct"], again["backstepping"][k]["mean_diff_pct"]
        assert rep["paired"]["backstepping"][k]["n"] <= 2 and (a == b or (math.isnan(a) and math.isnan(b)))
    assert rep["horizon"]["T_s"] == 90.0 and rep["horizon"]["rule"] == "set by --duration"
    report = write_report(rep, out)
    text = report.read_text()
    assert text.count(".png") >= 2 and "Paired differences against the fixed-rate meter" in text
    assert "| backstepping |" in text and "95 %" in text
    first = (out / "runs" / "open-loop_seed1" / "case.json").stat().st_mtime_ns
    rep2 = compare(["open-loop", "backstepping"], [1, 2], out, T=90.0, dt=30.0, workers=2, calibration=calibration,
                   progress=False)
    assert (out / "runs" / "open-loop_seed1" / "case.json").stat().st_mtime_ns == first  # reused
    assert rep2["table"] == rep["table"] and rep2["reused"] == 4 and rep2["ran"] == 0


def test_sumo_cli_one_run_and_bad_names(tmp_path, calibration, capsys):
    rc = main(["sumo", "--controller", "pi", "--duration", "60", "--seed", "2", "--calibration", calibration,
               "--scenario", "sumo-ngsim-idm", "--json", "--out", str(tmp_path / "one")])  # the four-lane plant: faster
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["controller"] == "pi" and d["seed"] == 2 and (tmp_path / "one" / "report.md").exists()
    rc = main(["sumo", "--controller", "mpc", "--duration", "60", "--calibration", calibration])
    assert rc == 2 and "unknown controller 'mpc'" in capsys.readouterr().err
    for bad in ("5-1", "1,x", "1,1", "-2", ""):
        rc = main(["sumo-compare", "--seeds", bad, "--calibration", calibration])
        err = capsys.readouterr().err
        assert rc == 2 and "--seeds" in err and len(err.strip().splitlines()) == 1, err
    rc = main(["sumo", "--duration", "60", "--calibration", str(tmp_path / "missing.json")])
    assert rc == 2 and "missing" in capsys.readouterr().err


def test_study_runs_on_the_sumo_plant(tmp_path):
    from cosim.study.robustness import ResultStore, StudyError, load_study, run_study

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


def test_compare_on_an_existing_scheduler(tmp_path, calibration):
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=50) as cluster:
        rep = compare(["open-loop", "pi"], [3, 4], tmp_path / "s", T=30.0, dt=30.0, calibration=calibration,
                      progress=False, scheduler=cluster.scheduler_address)
    assert not rep["errors"] and rep["ran"] == 4 and rep["paired_seeds"] == [3, 4]
    assert (tmp_path / "s" / "runs" / "pi_seed4" / "case.json").is_file()


def test_controllers_that_do_not_apply_are_skipped_from_the_default_set_or_refused():
    """The feedback operator's box holds tau >= 20 s at 500 m; sumo-ngsim's design model is tau 15 s there."""
    from cosim.study.sumo_compare import _applicable, design_scenario, plant_config

    design, config = design_scenario(scenario="sumo-ngsim"), plant_config("sumo-ngsim")
    names = ["open-loop", "backstepping", "no-control-feedback"]
    kept, skipped = _applicable(names, design, config, "sumo-ngsim", skip=True)
    assert kept == ["open-loop", "backstepping"]
    assert [s["controller"] for s in skipped] == ["no-control-feedback"] and "tau" in skipped[0]["reason"]
    with pytest.raises(ValueError, match="--controllers no-control-feedback: does not apply to scenario sumo-ngsim"):
        _applicable(names, design, config, "sumo-ngsim", skip=False)
    kept, skipped = _applicable(names, design_scenario(scenario="sumo-strong-waves"), plant_config("sumo-strong-waves"),
                                "sumo-strong-waves", skip=False)
    assert kept == names and not skipped
