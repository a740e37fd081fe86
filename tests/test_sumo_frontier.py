"""`cosim sumo-frontier`: the grid file, the plant overrides of a point, and a tiny run."""

import json

import pytest

from cosim.cli import main
from cosim.study.sumo_frontier import grid_points, load_grid, point_overrides, point_tag


def test_grid_file_points_and_overrides(tmp_path):
    p = tmp_path / "g.toml"
    p.write_text("[grid]\nr_max_veh_h = [720, 900]\ncc2_m = [6]\ndt_s = [20, 30]\n")
    g = load_grid(p)
    pts = grid_points(g)
    assert len(pts) == 4 and pts[0] == {"r_max_veh_h": 720.0, "cc2_m": 6.0, "dt_s": 20.0}
    assert point_tag(pts[0]) == "r_max_veh_h720_cc2_m6_dt_s20"
    plant, dt = point_overrides(pts[0])
    from cosim.study.sumo_compare import plant_config

    cfg = plant_config("sumo-strong-waves", **plant)
    assert dt == 20.0 and cfg.meter.r_max == pytest.approx(0.2)
    assert dict(cfg.demand.mix.car.cf_params)["cc2"] == 6.0
    assert dict(cfg.demand.mix.truck.cf_params) == {"cc2": 6.0, "cc7": 0.25}
    js = tmp_path / "g.json"
    js.write_text(json.dumps({"grid": {"dt_s": [30]}}))
    assert load_grid(js) == {"dt_s": [30.0]}


@pytest.mark.parametrize("text, msg", [
    ("[grid]\nfoo = [1]\n", "unknown knob grid.foo"),
    ("[grid]\nr_max_veh_h = [5000]\n", "outside [180, 1800]"),
    ("[grid]\ndt_s = [30, 30]\n", "twice"),
    ("[grid]\ncc2_m = ['a']\n", "list of numbers"),
    ("x = 1\n", "'grid' table"),
    ("[grid\n", "not valid TOML"),
])
def test_bad_grid_files_exit_2_with_one_line(tmp_path, capsys, text, msg):
    p = tmp_path / "g.toml"
    p.write_text(text)
    rc = main(["sumo-frontier", "--grid", str(p)])
    err = capsys.readouterr().err
    assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1, err


def test_duration_must_be_whole_periods_of_every_point(tmp_path, capsys):
    p = tmp_path / "g.toml"
    p.write_text("[grid]\ndt_s = [20, 30]\n")
    rc = main(["sumo-frontier", "--grid", str(p), "--duration", "50", "--seeds", "1-2", "--out", str(tmp_path / "o")])
    assert rc == 2 and "whole number of control periods" in capsys.readouterr().err


@pytest.mark.slow
def test_tiny_frontier_runs_paired_points(tmp_path, capsys):
    p = tmp_path / "g.toml"
    p.write_text("[grid]\nr_max_veh_h = [720, 900]\n")
    out = tmp_path / "f"
    rc = main(["sumo-frontier", "--grid", str(p), "--controller", "pi", "--seeds", "1-2", "--duration", "60",
               "--workers", "2", "--out", str(out), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and len(rep["points"]) == 2 and not rep["interrupted"]
    for r in rep["points"]:
        assert r["paired_seeds"] == [1, 2] and not r["errors"]
        assert set(r["paired"]) >= {"speed_std", "ttt_net_veh_h", "throughput_veh_h"}
    # the meter setting reached the plant: the two points' cases carry their own r_max
    cfg = json.loads((out / "r_max_veh_h720" / "runs" / "pi_seed1" / "case.json").read_text())["plant_config"]
    assert cfg["meter"]["r_max"] == pytest.approx(0.2)
    assert "| 720 | 60 | 2 |" in (out / "frontier.md").read_text()
