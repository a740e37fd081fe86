"""Car-following calibration: leader-follower pairs, per-driver fits, the population, the command."""

import json

import numpy as np
import pytest

from dataclasses import replace

from calibration.cf_fit import DEFAULT_SETUPS, FitSetup, fit_pair, population, sample_population
from calibration.cf_models import simulate_follower
from calibration.cf_pairs import Pair, extract_pairs, pairs_from_trajectories
from calibration.readers import Trajectories, write_ngsim
from cosim.cli import main
from cosim.sumo.drivers import drivers_scenario, type_parameter_table
from cosim.sumo.scenarios import DEFAULT_SCENARIO, load_sumo_scenario, read_scenario

SHIPPED = "data/ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"
IDM_TRUE = {"accel": 1.2, "decel": 2.0, "tau": 1.4, "minGap": 2.0}


def stop_and_go_leader(T=40.0, dt=0.1, x0=60.0):
    """A leader that slows from 8 m/s to 1 m/s and speeds up again (one wave), 0.1 s samples."""
    t = np.arange(0.0, T + 1e-9, dt)
    v = 4.5 + 3.5 * np.cos(2 * np.pi * t / 25.0)
    x = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
    return t, x, v


def idm_theta(params):
    return DEFAULT_SETUPS["idm"].theta([params[n] for n in DEFAULT_SETUPS["idm"].names])


def synthetic_pair(params=IDM_TRUE, step=0.5, x0_gap=25.0, action_step=None):
    """A follower driven by IDM with known parameters behind the stop-and-go leader, at 0.1 s frames
    (the model runs at ``step``, positions are interpolated to the frames)."""
    t, xl, vl = stop_and_go_leader()
    k = int(round(step / 0.1))
    xs, vs = simulate_follower("idm", idm_theta(params), xl[::k], vl[::k], xl[0] - x0_gap, vl[0], step,
                               action_step=action_step)
    ts = t[::k]
    return t[: (ts.size - 1) * k + 1], xl[: (ts.size - 1) * k + 1], vl[: (ts.size - 1) * k + 1], \
        np.interp(t[: (ts.size - 1) * k + 1], ts, xs), np.interp(t[: (ts.size - 1) * k + 1], ts, vs)


def test_pairs_of_the_shipped_data_are_counted_and_consistent():
    ps = extract_pairs(SHIPPED, lanes="1-6")
    r = ps.report
    assert r["source_of_leaders"] == "Preceding column"
    assert r["kept"] == len(ps.pairs) == 36 and r["long_enough"] == 36
    assert r["follower_runs_with_leader"] > 2000
    assert r["preceding_agrees_with_vehicle_ahead"] > 0.99
    for p in ps.pairs:
        assert p.duration >= 20.0 - 1e-9
        assert np.all(p.spacing > 0)  # the leader is ahead throughout
        assert np.all(np.diff(p.t) > 0)


def _two_vehicles(leader_frames, follower_frames, lane_leader=2):
    t_l, x_l, v_l = stop_and_go_leader()
    vid, t, x, v, lane = [], [], [], [], []
    for f in leader_frames:
        vid.append(1), t.append(t_l[f]), x.append(x_l[f]), v.append(v_l[f]), lane.append(lane_leader)
    for f in follower_frames:
        vid.append(2), t.append(t_l[f]), x.append(x_l[f] - 20.0), v.append(v_l[f]), lane.append(2)
    o = np.lexsort((np.array(t), np.array(vid)))
    arr = [np.asarray(a)[o] for a in (vid, t, x, v, lane)]
    return Trajectories(vehicle_id=arr[0].astype(np.int64), t=arr[1], x=arr[2], v=arr[3], lane=arr[4].astype(np.int64))


def test_a_pair_needs_its_leader_throughout_in_the_same_lane():
    full = range(0, 301)
    ok = pairs_from_trajectories(_two_vehicles(full, full), min_duration=20.0)
    assert ok.report["kept"] == 1 and ok.pairs[0].leader == 1 and ok.pairs[0].duration == pytest.approx(30.0)
    short = pairs_from_trajectories(_two_vehicles(full, range(0, 150)), min_duration=20.0)
    assert short.report["kept"] == 0 and short.report["long_enough"] == 0
    other_lane = pairs_from_trajectories(_two_vehicles(full, full, lane_leader=3), min_duration=20.0)
    assert other_lane.report["follower_runs_with_leader"] == 0  # no vehicle ahead in lane 2
    recorded = np.where(_two_vehicles(full, full).vehicle_id == 2, 1, 0)
    gone = _two_vehicles(range(0, 200), full)
    rec = np.where(gone.vehicle_id == 2, 1, 0)
    res = pairs_from_trajectories(gone, rec, min_duration=20.0)
    assert res.report["leader_not_observed_throughout"] == 1 and res.report["kept"] == 0
    assert recorded.sum() == 301


def test_pair_resampling_refuses_steps_off_the_frames():
    t, xl, vl, xf, vf = synthetic_pair()
    p = Pair(2, 1, 2, t, xf, vf, xl, vl)
    assert p.at_step(0.5).t[1] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="multiple"):
        p.at_step(0.25)


def test_idm_parameters_are_recovered_from_a_pair_it_generated():
    t, xl, vl, xf, vf = synthetic_pair()
    fit = fit_pair(DEFAULT_SETUPS["idm"], Pair(2, 1, 2, t, xf, vf, xl, vl), seed=3)
    assert fit["spacing_rmse_m"] < 0.05
    for name in ("accel", "tau", "minGap"):  # identified by this leader (decel: see the sensitivity)
        assert fit["params"][name] == pytest.approx(IDM_TRUE[name], rel=0.05), name
    assert fit["sensitivity"]["tau"] > 0.1 and fit["sensitivity"]["minGap"] > 0.1


def test_the_mixed_measure_recovers_the_idm_parameters_too():
    t, xl, vl, xf, vf = synthetic_pair()
    setup = replace(DEFAULT_SETUPS["idm"], objective="mixed")
    fit = fit_pair(setup, Pair(2, 1, 2, t, xf, vf, xl, vl), seed=3)
    assert fit["spacing_rmse_m"] < 0.05 and fit["speed_rmse_m_s"] < 0.02
    for name in ("accel", "tau", "minGap"):
        assert fit["params"][name] == pytest.approx(IDM_TRUE[name], rel=0.05), name


def test_the_mixed_measure_weighs_spacing_and_speed_by_the_recorded_series():
    """Its square is MSE_s / mean s^2 + MSE_v / mean v^2 of the follower simulated with the parameters."""
    from calibration.cf_fit import _arrays, _sse, simulate_pair

    t, xl, vl, xf, vf = synthetic_pair()
    pair = Pair(2, 1, 2, t, xf, vf, xl, vl)
    setup = replace(DEFAULT_SETUPS["idm"], objective="mixed")
    trial = [1.6, 1.0, 3.0]
    x, v = simulate_pair(setup, trial, pair)
    al, _, af, avf = _arrays(pair, setup)
    s_obs, s_sim = (al - af)[1:], (al - x)[1:]
    want = np.mean((s_sim - s_obs) ** 2) / np.mean(s_obs ** 2) + np.mean((v - avf)[1:] ** 2) / np.mean(avf[1:] ** 2)
    assert _sse(setup, [_arrays(pair, setup)])(trial) == pytest.approx(want, rel=1e-12)
    assert _sse(DEFAULT_SETUPS["idm"], [_arrays(pair, setup)])(trial) == pytest.approx(np.mean((s_sim - s_obs) ** 2))


def test_measures_of_fit_are_named_and_the_spacing_logs_keep_their_digest():
    with pytest.raises(ValueError, match="unknown measure of fit 'rmse'; allowed: spacing, mixed"):
        replace(DEFAULT_SETUPS["idm"], objective="rmse")
    # the digests the fit logs (fits-MODEL.jsonl) were written with before the measure was a choice
    assert DEFAULT_SETUPS["idm"].digest() == "e819cf1d6a83325a"
    assert DEFAULT_SETUPS["w99"].digest() == "de827eea31976fab"
    assert replace(DEFAULT_SETUPS["idm"], objective="mixed").digest() != DEFAULT_SETUPS["idm"].digest()


def test_population_keeps_correlations_and_bounds():
    setup = FitSetup("idm", free=(("accel", 0.2, 4.0), ("tau", 0.1, 3.0)))
    rng = np.random.default_rng(0)
    z = rng.multivariate_normal([0.0, 0.0], [[0.1, 0.08], [0.08, 0.1]], size=400)
    fits = [{"params": {"accel": float(np.exp(a)), "tau": float(np.exp(b))}} for a, b in z]
    pop = population(setup, fits)
    assert pop["correlation"][0][1] == pytest.approx(0.8, abs=0.06)
    draws = sample_population(pop, 2000, seed=1)
    a = np.log([d["accel"] for d in draws])
    b = np.log([d["tau"] for d in draws])
    assert np.corrcoef(a, b)[0, 1] == pytest.approx(0.8, abs=0.05)
    assert all(0.2 <= d["accel"] <= 4.0 and 0.1 <= d["tau"] <= 3.0 for d in draws)
    assert sample_population(pop, 5, seed=7) == sample_population(pop, 5, seed=7)


def synthetic_file(path, action_step=None):
    """Four pairs, each a follower of IDM_TRUE behind the stop-and-go leader, as an NGSIM table."""
    rows = {"vid": [], "t": [], "x": [], "v": [], "lane": []}
    for j in range(4):
        t, xl, vl, xf, vf = synthetic_pair(IDM_TRUE, action_step=action_step)
        for vid, xs, vs in ((10 * j + 1, xl, vl), (10 * j + 2, xf, vf)):
            rows["vid"] += [vid] * t.size
            rows["t"] += list(t + 100.0 * j)
            rows["x"] += list(xs)
            rows["v"] += list(vs)
            rows["lane"] += [1 + j] * t.size
    write_ngsim(path, rows["vid"], rows["t"], rows["x"], rows["v"], rows["lane"], frame_dt=0.1, decimals=6)
    return path


def test_command_recovers_the_driver_of_a_synthetic_file_and_resumes(tmp_path, capsys):
    data = synthetic_file(tmp_path / "synthetic.csv")
    out = tmp_path / "out"
    argv = ["sumo-drivers", str(data), "--model", "idm", "--lanes", "1-6", "--action-steps", "0.5", "--out", str(out),
            "--json"]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    m = rep["models"]["idm"]
    assert rep["pairs"]["kept"] == 4
    assert m["fit"]["median_spacing_rmse_m"] < 0.1
    assert m["population"]["median"]["tau"] == pytest.approx(IDM_TRUE["tau"], rel=0.05)
    assert m["cross_validation"]["held_out_median_spacing_rmse_m"] < 0.1
    assert len((out / "fits-idm.jsonl").read_text().splitlines()) == 4
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "4 of 4 pairs kept" in err  # the rerun fitted nothing again


def test_the_action_step_of_generated_drivers_is_the_one_chosen(tmp_path, capsys):
    data = synthetic_file(tmp_path / "synthetic.csv", action_step=1.0)
    argv = ["sumo-drivers", str(data), "--model", "idm", "--action-steps", "0.5,1,1.5", "--out",
            str(tmp_path / "out"), "--json"]
    assert main(argv) == 0
    m = json.loads(capsys.readouterr().out)["models"]["idm"]
    rows = {r["action_step_s"]: r for r in m["action_steps"]}
    assert m["setup"]["action_step_s"] == 1.0 and sorted(rows) == [0.5, 1.0, 1.5]
    assert rows[1.0]["median_spacing_rmse_m"] < 1e-3 < 0.5 * min(rows[0.5]["median_spacing_rmse_m"],
                                                                 rows[1.5]["median_spacing_rmse_m"])
    assert rows[1.0]["median_accel_spread_ratio"] == pytest.approx(1.0, abs=0.02)  # the generating model itself
    assert m["population"]["median"]["tau"] == pytest.approx(IDM_TRUE["tau"], rel=0.05)


@pytest.mark.parametrize("argv, needle", [
    (["--min-duration", "2"], "--min-duration"),
    (["--step", "0.25"], "--step"),
    (["--step", "nan"], "--step"),
    (["--seed", "-1"], "--seed"),
    (["--action-steps", "0.7"], "--action-steps"),
    (["--action-steps", "1,x"], "--action-steps"),
    (["--action-steps", "4"], "--action-steps"),
    (["no/such/file.csv"], "no/such/file.csv"),
])
def test_bad_options_are_refused_in_one_line(tmp_path, capsys, argv, needle):
    rc = main(["sumo-drivers", *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0]
    assert not (tmp_path / "o").exists()


def test_a_scenario_draws_its_cars_from_the_population(tmp_path):
    pop = {"parameters": ["accel", "tau", "minGap"], "log_shift": {"accel": 0.0, "tau": 0.0, "minGap": 0.0},
           "log_mean": {"accel": np.log(1.5), "tau": np.log(1.2), "minGap": np.log(2.5)},
           "log_cov": [[0.04, 0.0, 0.0], [0.0, 0.04, 0.03], [0.0, 0.03, 0.04]],
           "bounds": {"accel": [0.2, 4.0], "tau": [0.1, 3.0], "minGap": [0.3, 8.0]},
           "fixed": {"decel": 2.0, "delta": 4.0, "desiredSpeed": 30.0}, "median": {}, "drivers": 10}
    rep = {"data": "pairs.csv", "seed": 0, "pairs": {"kept": 10, "min_duration_s": 20.0},
           "models": {"idm": {"setup": {"step_s": 0.5}, "population": pop,
                              "fit": {"median_spacing_rmse_m": 0.5, "median_spacing_nrmse_pct": 4.0},
                              "cross_validation": {"held_out_median_spacing_nrmse_pct": 20.0}}}}
    d = drivers_scenario(read_scenario("sumo-ngsim-i80"), rep, "idm", 200, 3, "with-drivers")
    path = tmp_path / "with-drivers.json"
    path.write_text(json.dumps(d))
    cfg = load_sumo_scenario(str(path))
    table = type_parameter_table(cfg.demand.mix)
    assert len(table["tau"]) == 200 and np.all(table["decel"] == 2.0) and np.all(table["delta"] == 4.0)
    assert all(vt.carFollowModel == "IDM" for vt, _ in cfg.demand.mix.car_shares())
    assert sum(s for _, s in cfg.demand.mix.car_shares()) == pytest.approx(1.0)
    lt, lg = np.log(table["tau"]), np.log(table["minGap"])
    assert np.exp(np.median(lt)) == pytest.approx(1.2, rel=0.05)
    assert np.corrcoef(lt, lg)[0, 1] == pytest.approx(0.75, abs=0.12)  # the correlation is kept
    assert d["drivers"]["types"] == 200 and d["drivers"]["pairs"] == 10 and d["drivers"]["draw_seed"] == 3
    assert "--types 200 --draw-seed 3 --base sumo-ngsim-i80" in d["drivers"]["made_by"]  # what reruns the draw
    again = drivers_scenario(read_scenario("sumo-ngsim-i80"), rep, "idm", 200, 3, "with-drivers")
    assert again == d  # seeded


def test_command_writes_a_scenario_with_the_fitted_drivers(tmp_path, capsys):
    scen = tmp_path / "mine.json"
    argv = ["sumo-drivers", "--model", "idm", "--out", str(tmp_path / "o"), "--scenario-out", str(scen),
            "--types", "20", "--action-steps", "0.5,1", "--json"]
    assert main(argv) == 0
    rep = json.loads(capsys.readouterr().out)
    d = json.loads(scen.read_text())
    assert rep["scenario_out"]["types"] == 20 and d["drivers"]["model"] == "idm"
    act = rep["models"]["idm"]["setup"]["action_step_s"]
    assert d["drivers"]["action_step_s"] == act and "--action-steps 0.5,1" in d["drivers"]["made_by"]
    assert "--types 20 " in d["drivers"]["made_by"] and "--draw-seed" not in d["drivers"]["made_by"]
    cars = [v["vtype"] for v in d["config"]["demand"]["mix"]["variants"]] + [d["config"]["demand"]["mix"]["car"]]
    assert {c["actionStepLength"] for c in cars} == {None if act == 0.5 else act}
    assert len(d["config"]["demand"]["mix"]["variants"]) == 19
    med = rep["models"]["idm"]["population"]["median"]
    assert d["drivers"]["population"]["median"] == med


def test_command_fits_with_the_mixed_measure_and_says_so(tmp_path, capsys):
    data = synthetic_file(tmp_path / "synthetic.csv")
    scen = tmp_path / "mixed.json"
    argv = ["sumo-drivers", str(data), "--model", "idm", "--objective", "mixed", "--out", str(tmp_path / "o"),
            "--scenario-out", str(scen), "--types", "4"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "measure of fit mixed" in out
    rep = json.loads((tmp_path / "o" / "drivers.json").read_text())
    m = rep["models"]["idm"]
    assert m["setup"]["measure"] == "mixed" and m["setup"]["objective"].startswith("spacing and speed errors")
    assert m["population"]["median"]["tau"] == pytest.approx(IDM_TRUE["tau"], rel=0.05)
    d = json.loads(scen.read_text())["drivers"]
    assert d["measure"] == "mixed" and d["made_by"].endswith(f"--objective mixed --types 4 --base {DEFAULT_SCENARIO}")


def test_the_mixed_fit_preset_draws_the_drivers_a_fresh_fit_gives(tmp_path, capsys):
    """sumo-ngsim-idm-mixed's cars are the ones its recorded command draws from the shipped data."""
    argv = ["sumo-drivers", "--model", "idm", "--objective", "mixed", "--out", str(tmp_path / "o"),
            "--scenario-out", str(tmp_path / "again.json"), "--base", "sumo-ngsim-idm"]
    assert main(argv) == 0
    capsys.readouterr()
    preset = read_scenario("sumo-ngsim-idm-mixed")
    again = json.loads((tmp_path / "again.json").read_text())
    assert preset["drivers"]["made_by"] == again["drivers"]["made_by"]
    assert preset["drivers"]["made_by"].endswith("--objective mixed --base sumo-ngsim-idm")
    assert preset["config"]["demand"]["mix"] == again["config"]["demand"]["mix"]
    assert preset["drivers"]["population"] == again["drivers"]["population"]


@pytest.mark.parametrize("name", ["sumo-ngsim-idm", "sumo-ngsim-idm-mixed", "sumo-ngsim-idm-hier"])
def test_a_drivers_preset_names_the_base_it_was_drawn_into(name):
    """made_by's --base is the shipped scenario the preset's description starts from, and drawing its
    recorded population into that base's vehicle mix gives the preset's drivers, whatever the default is."""
    from cosim.sumo.drivers import population_mix

    scen = read_scenario(name)
    d, made_by = scen["drivers"], scen["drivers"]["made_by"].split()
    base = made_by[made_by.index("--base") + 1]
    assert base != name and scen["description"].startswith(base)
    drawn = population_mix(load_sumo_scenario(base).demand.mix, "idm", d["population"], d["types"], d["draw_seed"])
    ours, again = type_parameter_table(load_sumo_scenario(name).demand.mix), type_parameter_table(drawn)
    for k in d["population"]["median"]:
        np.testing.assert_array_equal(ours[k], again[k])


@pytest.mark.parametrize("name", ["sumo-ngsim-idm", "sumo-ngsim-idm-mixed"])
def test_a_preset_is_one_draw_of_the_population_it_records(name):
    """The preset's cars are population_mix of its recorded population at its draw seed; another draw
    seed (bench/realism_over_draws.py: 1000 + the run seed) gives other drivers of the same population."""
    from cosim.sumo.drivers import population_mix

    d = read_scenario(name)["drivers"]
    cfg = load_sumo_scenario(name)
    again = population_mix(cfg.demand.mix, "idm", d["population"], d["types"], d["draw_seed"])
    assert again == cfg.demand.mix
    other = type_parameter_table(population_mix(cfg.demand.mix, "idm", d["population"], d["types"], 1000))
    mine = type_parameter_table(cfg.demand.mix)
    assert other["accel"].size == mine["accel"].size == 100 and not np.array_equal(other["accel"], mine["accel"])


def test_command_writes_the_drivers_headway_noise(tmp_path, capsys):
    """--scenario-noise fitted: the noise of the IDM report; SIGMA,CORRELATION: the one given."""
    rep = None
    for arg, name in (("fitted", "fitted.json"), ("0.1,5", "given.json")):
        argv = ["sumo-drivers", "--model", "idm", "--out", str(tmp_path / "o"), "--scenario-out", str(tmp_path / name),
                "--types", "5", "--scenario-noise", arg, "--json"]
        assert main(argv) == 0
        rep = json.loads(capsys.readouterr().out)
        d = json.loads((tmp_path / name).read_text())
        noise = d["config"]["driver_noise"]
        assert d["drivers"]["noise"]["sigma"] == noise["sigma"] and f"--scenario-noise {arg}" in d["drivers"]["made_by"]
        assert load_sumo_scenario(str(tmp_path / name)).driver_noise.sigma == noise["sigma"]
        fitted = rep["models"]["idm"]["noise"]
        if arg == "fitted":
            assert noise == fitted["noise"] and d["drivers"]["noise"]["source"] == "fitted on the pairs"
        else:
            assert noise == {"sigma": 0.1, "correlation_s": 5.0, "period_s": 1.0}
    nz = rep["models"]["idm"]["noise"]
    assert nz["deterministic"]["median_accel_spread_ratio"] < 0.95
    assert {c["correlation_s"] for c in nz["candidates"]} == {2.0, 5.0, 10.0, 20.0}


def test_noise_without_a_scenario_is_refused(tmp_path, capsys):
    assert main(["sumo-drivers", "--scenario-noise", "fitted", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--scenario-noise fitted: needs --scenario-out" in err[0]


@pytest.mark.parametrize("argv, needle", [
    (["--scenario-noise", "x"], "--scenario-noise x"),
    (["--scenario-noise", "3,5"], "--scenario-noise 3,5"),
    (["--scenario-noise", "0.1,0"], "--scenario-noise 0.1,0"),
    (["--scenario-noise", "fitted", "--scenario-model", "w99"], "--scenario-noise"),
])
def test_bad_noise_options_are_refused_in_one_line(tmp_path, capsys, argv, needle):
    rc = main(["sumo-drivers", *argv, "--scenario-out", str(tmp_path / "s.json"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "o").exists() and not (tmp_path / "s.json").exists()
