"""Drivers drawn afresh for every run (``SumoPlantConfig.driver_draw``): the plant's run seed picks the draw,
the scenario file records it, bad draws are refused, plants without it keep their digests."""

import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest

from cosim.cli import main
from cosim.sumo.config import DriverDraw, SumoPlantConfig
from calibration.cf_fit import median_interval, recentred, sample_population
from cosim.sumo.drivers import driver_draw, drivers_scenario, population_mix, run_mix, type_parameter_table
from cosim.sumo.plant import SumoPlant
from cosim.sumo.scenarios import load_sumo_scenario, read_scenario, scenario_names

PRESET = "sumo-ngsim-idm-mixed"
POP = read_scenario(PRESET)["drivers"]["population"]


def per_run(name: str = PRESET, seed_offset: int = 1000) -> SumoPlantConfig:
    cfg = load_sumo_scenario(name)
    return replace(cfg, driver_draw=driver_draw(read_scenario(name)["drivers"], cfg.step_length, seed_offset))


def test_each_run_seed_draws_its_own_drivers_from_the_population():
    cfg = per_run()
    d = read_scenario(PRESET)["drivers"]
    for seed in (0, 7):
        mix = run_mix(cfg.driver_draw, cfg.demand.mix, seed)
        assert mix == population_mix(cfg.demand.mix, "idm", d["population"], d["types"], 1000 + seed)
    a, b = (type_parameter_table(run_mix(cfg.driver_draw, cfg.demand.mix, s)) for s in (0, 1))
    assert a["tau"].size == b["tau"].size == 100 and not np.array_equal(a["tau"], b["tau"])
    assert run_mix(cfg.driver_draw, cfg.demand.mix, 3) == run_mix(cfg.driver_draw, cfg.demand.mix, 3)  # seeded
    # the base car's own attributes (length, desired speeds, lane changing) are every draw's
    assert {vt.length for vt, _ in run_mix(cfg.driver_draw, cfg.demand.mix, 5).car_shares()} == {cfg.demand.mix.car.length}


def test_the_plant_writes_the_run_seeds_drivers_into_its_routes(tmp_path):
    cfg = per_run()
    plant = SumoPlant(cfg, work_dir=tmp_path / "run")
    _, demand = plant._write_run_files(4)
    assert demand.mix == run_mix(cfg.driver_draw, cfg.demand.mix, 4)
    routes = (tmp_path / "run" / "demand.rou.xml").read_text()
    taus = sorted(float(t) for t in re.findall(r'<vType id="idm\d+"[^>]* tau="([0-9.]+)"', routes))
    assert taus == sorted(np.round(type_parameter_table(demand.mix)["tau"], 4).tolist())
    fixed = SumoPlant(load_sumo_scenario(PRESET), work_dir=tmp_path / "fixed")
    assert fixed._write_run_files(4)[1].mix == load_sumo_scenario(PRESET).demand.mix  # without a draw: the file's cars


def test_the_draw_reads_back_from_the_config_and_plants_without_it_keep_their_digest():
    cfg = per_run(seed_offset=5)
    d = json.loads(json.dumps(cfg.to_dict()))
    back = SumoPlantConfig.from_dict(d)
    assert back == cfg and back.driver_draw.draw_seed(2) == 7
    for name in scenario_names():  # only the presets that draw per run carry the key
        cfg_n = load_sumo_scenario(name)
        assert ("driver_draw" in cfg_n.to_dict()) == (read_scenario(name).get("drivers", {}).get("draw") == "per run")


@pytest.mark.parametrize("change, needle", [
    ({"model": "krauss"}, "model"),
    ({"types": 1}, "types"),
    ({"types": 2.5}, "types"),
    ({"seed_offset": -1}, "seed_offset"),
    ({"action_step_s": 0.0}, "action_step_s"),
    ({"population": {"parameters": ["tau"]}}, "log_mean"),
    ({"population": {**POP, "kind": "gaussian"}}, "kind"),
    ({"population": {**POP, "kind": "empirical"}}, "values"),
    ({"population": {**POP, "kind": "empirical", "values": [[1.0, 2.0]]}}, "values"),
])
def test_bad_draws_are_refused_naming_the_key(change, needle):
    good = per_run().driver_draw.to_dict()
    with pytest.raises(ValueError, match=needle):
        DriverDraw(**{**good, **change})


def test_a_draw_acting_off_the_plants_step_is_refused():
    cfg = per_run()
    with pytest.raises(ValueError, match="action_step_s 0.7 s must be a multiple"):
        replace(cfg, driver_draw=replace(cfg.driver_draw, action_step_s=0.7))
    d = cfg.to_dict()
    d["driver_draw"]["bogus"] = 1
    with pytest.raises(ValueError, match="unknown driver_draw key"):
        SumoPlantConfig.from_dict(d)


def test_command_writes_a_scenario_that_draws_per_run(tmp_path, capsys):
    scen = tmp_path / "fresh.json"
    argv = ["sumo-drivers", "--model", "idm", "--out", str(tmp_path / "o"), "--scenario-out", str(scen),
            "--base", PRESET, "--types", "10", "--scenario-draw", "per-run"]
    assert main(argv) == 0
    assert "drawn (afresh for every run)" in capsys.readouterr().out
    d = json.loads(scen.read_text())
    assert d["drivers"]["draw"] == "per run" and d["drivers"]["made_by"].endswith("--scenario-draw per-run")
    cfg = load_sumo_scenario(str(scen))
    assert cfg.driver_draw.types == 10 and cfg.driver_draw.seed_offset == 1000
    assert cfg.driver_draw.population == d["drivers"]["population"]
    assert "drawn afresh for every run" in d["description"]


def test_an_empirical_population_draws_the_fitted_drivers_themselves():
    rows = [[1.0, 0.5, 2.0], [2.0, 1.5, 1.0], [3.0, 1.0, 4.0]]
    pop = {**POP, "kind": "empirical", "values": rows}
    drawn = sample_population(pop, 60, seed=3)
    assert drawn == sample_population(pop, 60, seed=3) != sample_population(pop, 60, seed=4)
    got = [[d[k] for k in POP["parameters"]] for d in drawn]
    assert all(r in rows for r in got) and all(r in got for r in rows)  # each driver whole, every one drawn
    assert "kind" not in POP and len(sample_population(POP, 60, seed=3)) == 60  # the log-normal one unchanged


def test_the_command_writes_an_empirical_per_run_population(tmp_path, capsys):
    argv = ["sumo-drivers", "--model", "idm", "--out", str(tmp_path / "o"), "--json"]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    d = drivers_scenario(read_scenario(PRESET), rep, "idm", 10, 1, "e", per_run=True, population="empirical")
    pop = d["drivers"]["population"]
    fitted = [[round(f["params"][k], 4) for k in pop["parameters"]] for f in rep["models"]["idm"]["per_pair"]]
    assert pop["kind"] == "empirical" and pop["values"] == fitted
    assert d["drivers"]["made_by"].endswith(f"--scenario-population empirical --types 10 --base {PRESET} --scenario-draw per-run")
    cfg = SumoPlantConfig.from_dict(d["config"])
    taus = {round(r[pop["parameters"].index("tau")], 4) for r in fitted}
    assert set(np.round(type_parameter_table(run_mix(cfg.driver_draw, cfg.demand.mix, 2))["tau"], 4)) <= taus
    rc = main(["sumo-drivers", "--scenario-population", "empirical", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--scenario-population empirical: needs --scenario-out" in err[0]


def test_a_per_run_draw_without_a_scenario_is_refused(tmp_path, capsys):
    rc = main(["sumo-drivers", "--scenario-draw", "per-run", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--scenario-draw per-run: needs --scenario-out" in err[0]


def test_the_hov_preset_draws_the_mixed_fit_population_for_every_run():
    """sumo-ngsim-idm-hov: the population of sumo-ngsim-idm-mixed (the same fit, recorded by the same command
    with --scenario-draw per-run), an HOV lane and 17 % HOVs, its -vsl and -gantries variants the same plant."""
    cfg = load_sumo_scenario("sumo-ngsim-idm-hov")
    d = read_scenario("sumo-ngsim-idm-hov")["drivers"]
    assert cfg.driver_draw.population == read_scenario(PRESET)["drivers"]["population"] == d["population"]
    assert d["draw"] == "per run" and d["made_by"].endswith("--objective mixed --scenario-draw per-run")
    assert (cfg.network.lanes, cfg.network.hov_lanes, cfg.demand.mix.hov_share) == (5, 1, 0.17)
    for variant in ("sumo-ngsim-idm-hov-vsl", "sumo-ngsim-idm-hov-gantries"):
        v = load_sumo_scenario(variant)
        assert v.driver_draw == cfg.driver_draw and v.demand == cfg.demand and v.network.hov_lanes == 1


def test_a_recentred_population_moves_its_median_and_keeps_its_spread():
    lo, hi = median_interval(POP, "tau")
    fitted = math.exp(POP["log_mean"]["tau"]) - POP["log_shift"]["tau"]
    half = 1.96 * math.sqrt(POP["log_cov"][1][1] / POP["drivers"])
    assert (lo, hi) == pytest.approx((fitted * math.exp(-half), fitted * math.exp(half)))
    new = recentred(POP, {"tau": hi})
    assert new["log_cov"] == POP["log_cov"] and new["log_mean"]["accel"] == POP["log_mean"]["accel"]
    assert POP["median"]["tau"] != hi  # the population it came from is unchanged
    taus = np.array([d["tau"] for d in sample_population(new, 4000, seed=5)])
    base = np.array([d["tau"] for d in sample_population(POP, 4000, seed=5)])
    assert np.median(taus) / np.median(base) == pytest.approx(hi / fitted, rel=0.01)
    iqr = [np.subtract(*np.percentile(np.log(x), [75, 25])) for x in (taus, base)]
    assert iqr[0] == pytest.approx(iqr[1], rel=0.03)  # the spread kept (the tails clipped at the bounds)
    with pytest.raises(ValueError, match=r"median of tau = .*: outside \[.*\], the 95 % interval"):
        recentred(POP, {"tau": hi * 1.01})
    with pytest.raises(ValueError, match="median of decel: not a parameter"):
        recentred(POP, {"decel": 2.0})
    with pytest.raises(ValueError, match="empirical population"):
        recentred({**POP, "kind": "empirical", "values": [[1.0, 1.0, 2.0]]}, {"tau": fitted})


def test_the_command_writes_a_recentred_scenario_and_refuses_a_median_the_data_do_not_admit(tmp_path, capsys):
    scen = tmp_path / "m.json"
    argv = ["sumo-drivers", "--model", "idm", "--out", str(tmp_path / "o"), "--scenario-out", str(scen),
            "--base", PRESET, "--types", "10", "--scenario-draw", "per-run", "--json"]
    assert main(argv) == 0
    pop = json.loads(capsys.readouterr().out)["models"]["idm"]["population"]
    lo, hi = median_interval(pop, "tau")
    target = round((lo + pop["median"]["tau"]) / 2, 3)
    assert main(argv + ["--scenario-median", f"tau={target}"]) == 0
    capsys.readouterr()
    d = json.loads(scen.read_text())
    got = d["drivers"]["population"]
    assert got["median"]["tau"] == target and got["recentred"]["tau"]["fitted"] == pop["median"]["tau"]
    assert got["recentred"]["tau"]["interval_95"] == pytest.approx([lo, hi])
    assert f"--scenario-median tau={target:g}" in d["drivers"]["made_by"]
    assert load_sumo_scenario(str(scen)).driver_draw.population["log_mean"]["tau"] == pytest.approx(math.log(target))
    for extra, needle in ((["--scenario-median", f"tau={hi * 1.05:.3f}"], "the 95 % interval"),
                          (["--scenario-median", "tau=-1"], "positive values"),
                          (["--scenario-median", "tau=1", "--scenario-population", "empirical"], "needs --scenario-population lognormal")):
        rc = main(argv + extra)
        err = capsys.readouterr().err
        assert rc == 2 and "Traceback" not in err and "--scenario-median" in err.splitlines()[-1], err
        assert needle in err.splitlines()[-1]
    rc = main(["sumo-drivers", "--scenario-median", "tau=1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--scenario-median tau=1: needs --scenario-out" in err[0]


def test_the_hierarchical_preset_draws_the_15_s_population_recentred_within_its_interval():
    """sumo-ngsim-idm-hier: the HOV plant's network, demand and meter (sumo-ngsim-idm-hov) with the population
    estimated hierarchically on the pairs of at least 15 s, its median tau moved to 1.08 s inside the 95 %
    interval of the fitted median, every run drawing its own drivers."""
    cfg = load_sumo_scenario("sumo-ngsim-idm-hier")
    hov = load_sumo_scenario("sumo-ngsim-idm-hov")
    d = read_scenario("sumo-ngsim-idm-hier")["drivers"]
    pop = d["population"]
    assert cfg.network == hov.network and cfg.meter == hov.meter and cfg.demand.mainline == hov.demand.mainline
    assert cfg.driver_draw.population == pop and d["draw"] == "per run"
    assert d["pairs"] == 97 and d["min_duration_s"] == 15.0 and pop["estimator"] == "hierarchical"
    assert pop["median"]["tau"] == 1.08 and pop["log_mean"]["tau"] == pytest.approx(math.log(1.08))
    lo, hi = pop["recentred"]["tau"]["interval_95"]
    assert lo < pop["recentred"]["tau"]["fitted"] < 1.08 < hi
    assert d["made_by"].endswith("--population-fit hierarchical --base sumo-ngsim-idm-hov --scenario-median tau=1.08 --scenario-draw per-run")
    vsl = load_sumo_scenario("sumo-ngsim-idm-hier-vsl")  # the inlet zone of sumo-ngsim-idm-vsl on this plant
    assert vsl.driver_draw == cfg.driver_draw and vsl.demand == cfg.demand and vsl.network.hov_lanes == 1
    assert vsl.network.vsl_length == 250.0 and vsl.vsl == load_sumo_scenario("sumo-ngsim-idm-vsl").vsl
    gantries = load_sumo_scenario("sumo-ngsim-idm-hier-gantries")
    assert gantries.driver_draw == cfg.driver_draw and gantries.network.gantries == (250.0, 500.0, 750.0)
