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


def test_the_speed_limits_authority_is_a_knob_of_scenarios_with_zones():
    from cosim.study.sumo_compare import plant_config

    plant, _ = point_overrides({"vsl_min_kmh": 50.0})
    cfg = plant_config("sumo-ngsim-idm-gantries", **plant)
    base = plant_config("sumo-ngsim-idm-gantries")
    assert cfg.vsl.v_min == pytest.approx(50.0 / 3.6) and cfg.vsl.v_max == base.vsl.v_max
    assert cfg.network == base.network and cfg.meter == base.meter
    with pytest.raises(ValueError, match="no speed-limit zone"):
        plant_config("sumo-ngsim-idm", **plant)


def test_the_gantry_spacing_is_a_knob_of_scenarios_with_gantries(tmp_path):
    from cosim.study.sumo_compare import plant_config

    base = plant_config("sumo-ngsim-idm-gantries")
    for s, expected in ((250.0, [250.0, 500.0, 750.0]), (333.333, [333.333, 666.666]), (500.0, [500.0])):
        plant, _ = point_overrides({"gantry_spacing_m": s}, "sumo-ngsim-idm-gantries")
        cfg = plant_config("sumo-ngsim-idm-gantries", **plant)
        assert cfg.network.gantries == pytest.approx(tuple(expected))
        assert cfg.network.vsl_length == base.network.vsl_length and cfg.vsl == base.vsl
    with pytest.raises(ValueError, match="has no gantries inside the segment"):
        point_overrides({"gantry_spacing_m": 250.0}, "sumo-ngsim-idm-vsl")
    p = tmp_path / "g.toml"  # zones of 250 m do not fit 200 m apart: refused before any run, in one line
    p.write_text("[grid]\ngantry_spacing_m = [200]\n")
    rc = main(["sumo-frontier", "--grid", str(p), "--scenario", "sumo-ngsim-idm-gantries", "--controller",
               "cascade-backstepping", "--seeds", "1", "--out", str(tmp_path / "o")])
    assert rc == 2


def test_ramp_demand_sets_the_demand_the_fixed_rate_and_keeps_the_other_knobs(tmp_path):
    from cosim.study.sumo_compare import plant_config
    from cosim.study.sumo_frontier import demand_overrides

    p = tmp_path / "g.toml"
    p.write_text("[grid]\nramp_demand_veh_h = [540]\ncc2_m = [12]\n")
    (pt,) = grid_points(load_grid(p))
    plant, dt = point_overrides(pt, "sumo-ngsim-i80")  # cc2 is a W99 knob: a W99 scenario
    cfg = plant_config("sumo-ngsim-i80", **plant)
    base = plant_config("sumo-ngsim-i80")
    assert cfg.demand.ramp.kind == "constant" and cfg.demand.ramp.base == pytest.approx(0.15)
    assert cfg.q_warmup == pytest.approx(base.meter.capacity - 0.15)  # the fixed rate releases the demand
    assert dict(cfg.demand.mix.car.cf_params)["cc2"] == 12.0
    assert cfg.demand.mainline == base.demand.mainline and cfg.meter == base.meter and dt == 30.0
    assert demand_overrides({"cc2_m": 8.0}) == {}
    assert point_overrides({"cc2_m": 8.0})[0] == {"cc2": 8.0}  # no demand knob: the scenario's own demand and rate
    with pytest.raises(ValueError, match="outside the meter's range \\[180, 540\\]"):
        demand_overrides({"r_max_veh_h": 540.0, "ramp_demand_veh_h": 720.0})
    # on a named scenario the fixed rate is relative to that scenario's meter capacity
    ngsim = plant_config("sumo-ngsim")
    assert ngsim.meter.capacity != base.meter.capacity
    assert demand_overrides(pt, "sumo-ngsim")["warmup_q_out"] == pytest.approx(ngsim.meter.capacity - 0.15)
    assert plant_config("sumo-ngsim", **point_overrides(pt, "sumo-ngsim")[0]).network == ngsim.network


def test_design_calibration_is_reused_only_for_its_operating_point(tmp_path, monkeypatch):
    import cosim.study.sumo_frontier as sf
    from cosim.study.sumo_frontier import design_calibration

    made = []

    def fake_calibrate(config, seed, T, out):  # records the call; writes what the reuse check reads
        made.append((config.demand.ramp.base, config.q_warmup, seed, T))
        out.write_text(json.dumps({"sumo": {"open_loop_command": config.q_warmup, "config": config.to_dict()}}))

    monkeypatch.setattr(sf, "calibrate_segment", fake_calibrate)  # the name the frontier module calls
    assert design_calibration({"cc2_m": 8.0}, tmp_path, progress=False) is None
    pt = {"ramp_demand_veh_h": 540.0, "cc2_m": 8.0}
    path = design_calibration(pt, tmp_path, progress=False)
    assert path.name == "ramp_demand_veh_h540_calibration.json" and len(made) == 1
    assert made[0][0] == pytest.approx(0.15) and made[0][2:] == (0, 1800.0)
    assert design_calibration({**pt, "cc2_m": 12.0}, tmp_path, progress=False) == path and len(made) == 1
    data = json.loads(path.read_text())
    data["sumo"]["config"]["warmup_q_out"] += 0.01  # made on another fixed rate: calibrated again
    path.write_text(json.dumps(data))
    design_calibration(pt, tmp_path, progress=False)
    assert len(made) == 2
    design_calibration(pt, tmp_path, progress=False, scenario="sumo-ngsim")  # another scenario's plant
    assert len(made) == 3
    assert design_calibration(pt, tmp_path, progress=False, scenario="sumo-ngsim") == path and len(made) == 3


@pytest.mark.parametrize("text, msg", [
    ("[grid]\nfoo = [1]\n", "unknown knob grid.foo"),
    ("[grid]\nr_max_veh_h = [5000]\n", "outside [180, 1800]"),
    ("[grid]\ndt_s = [30, 30]\n", "twice"),
    ("[grid]\ncc2_m = ['a']\n", "list of numbers"),
    ("x = 1\n", "'grid' table"),
    ("[grid\n", "not valid TOML"),
    ("[grid]\nramp_demand_veh_h = [2000]\n", "grid.ramp_demand_veh_h = 2000 is outside [36, 1800]"),
    ("[grid]\nramp_demand_veh_h = [100]\n", "ramp_demand_veh_h = 100 is outside the meter's range [180, 900] veh/h"),
    ("[grid]\nramp_demand_veh_h = [720]\nr_max_veh_h = [540, 900]\n", "outside the meter's range [180, 540]"),
])
def test_bad_grid_files_exit_2_with_one_line(tmp_path, capsys, text, msg):
    p = tmp_path / "g.toml"
    p.write_text(text)
    rc = main(["sumo-frontier", "--grid", str(p), "--out", str(tmp_path / "o")])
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
    rc = main(["sumo-frontier", "--grid", str(p), "--scenario", "sumo-ngsim", "--controller", "pi", "--seeds", "1-2",
               "--duration", "60", "--workers", "1", "--out", str(out), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and len(rep["points"]) == 2 and not rep["interrupted"] and rep["scenario"] == "sumo-ngsim"
    for r in rep["points"]:
        assert r["paired_seeds"] == [1, 2] and not r["errors"]
        assert set(r["paired"]) >= {"speed_std", "ttt_net_veh_h", "throughput_veh_h"}
    # the meter setting reached the plant: the two points' cases carry their own r_max
    cfg = json.loads((out / "r_max_veh_h720" / "runs" / "pi_seed1" / "case.json").read_text())["plant_config"]
    assert cfg["meter"]["r_max"] == pytest.approx(0.2)
    assert cfg["network"]["segment_length"] == 2000.0  # the named scenario's plant, not the default's
    md = (out / "frontier.md").read_text()
    assert md.startswith("Scenario sumo-ngsim.")
    assert "| 720 | 60 | 2 |" in md and "| 720 | pi |" in md and set(rep["points"][0]["means"]) == {"open-loop", "pi"}


def test_calibration_option_is_refused_when_the_demand_varies(tmp_path, capsys):
    p = tmp_path / "g.toml"
    p.write_text("[grid]\nramp_demand_veh_h = [288, 540]\n")
    rc = main(["sumo-frontier", "--grid", str(p), "--calibration", "fd", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "calibrated per demand level" in err and len(err.strip().splitlines()) == 1, err


def test_loop_means_and_their_table(tmp_path):
    import math

    from cosim.study.sumo_frontier import format_frontier, loop_means

    for n, q in (("open-loop", 10.0), ("backstepping", 20.0)):
        for sd in (1, 2):
            d = tmp_path / "runs" / f"{n}_seed{sd}"
            d.mkdir(parents=True)
            d.joinpath("case.json").write_text(json.dumps({
                "speed_std": 2.0, "waves_per_cell": sd, "ramp_flow_veh_h": 500.0 + sd, "ramp_queue_mean": q * sd,
                "ramp_queue_max": 3 * q, "tracking": {"rms_veh_h": 100.0 * sd}, "saturated_share": None}))
    m = loop_means(tmp_path, ["open-loop", "backstepping"], [1, 2])
    assert m["open-loop"]["speed_std"] == pytest.approx(7.2) and m["open-loop"]["waves_per_cell"] == 1.5
    assert m["backstepping"]["ramp_queue_mean"] == 30.0 and m["backstepping"]["tracking_rms_veh_h"] == 150.0
    assert math.isnan(m["open-loop"]["saturated_share"])  # a missing value is not a zero
    rep = {"controller": "backstepping", "baseline": "open-loop", "grid": {"cc2_m": [8.0]},
           "points": [{"point": {"cc2_m": 8.0}, "T_s": 60.0, "paired_seeds": [1, 2], "paired": {}, "means": m}]}
    md = format_frontier(rep)
    assert "| 8 | backstepping | 7.2 | 1.5 | 502 | 30 | 60 | 150 | nan |" in md


def test_points_that_differ_in_the_speed_limits_authority_share_the_baseline(tmp_path, capsys):
    p = tmp_path / "g.toml"
    p.write_text("[grid]\nvsl_min_kmh = [30, 50]\n")
    out = tmp_path / "f"
    rc = main(["sumo-frontier", "--grid", str(p), "--scenario", "sumo-ngsim-vsl", "--controller", "vsl-backstepping",
               "--seeds", "1-2", "--duration", "60", "--workers", "1", "--out", str(out), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and [r["paired_seeds"] for r in rep["points"]] == [[1, 2], [1, 2]]
    first, second = (json.loads((out / t / "runs" / "open-loop_seed1" / "case.json").read_text())
                     for t in ("vsl_min_kmh30", "vsl_min_kmh50"))
    assert second["shared_from"] == "vsl_min_kmh30" and "shared_from" not in first  # copied, and not run again
    assert second["plant_config"]["vsl"]["v_min"] == pytest.approx(50 / 3.6)
    ctrl = json.loads((out / "vsl_min_kmh50" / "runs" / "vsl-backstepping_seed1" / "case.json").read_text())
    assert ctrl["plant_config"] == second["plant_config"]  # the same plant as the controller's run
    assert {k: v for k, v in first.items() if k != "plant_config" and k != "shared_from"} == \
        {k: v for k, v in second.items() if k != "plant_config" and k != "shared_from"}
