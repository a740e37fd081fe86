"""The realism statistics (cosim.sumo.realism) on analytic kinematic-wave trajectories with a known
oscillation period and wave speed, the scenario presets' round trip, and the sumo-realism CLI."""

import json
import math

import numpy as np
import pytest

from cosim.sumo.realism import (RATIO_KEYS, SEED_KEYS, STAT_KEYS, TARGETS, RealismWindow, acf_period, lag_of, ratios, realism_stats,
                                spectral_period, trajectory_stats)

KMH = 3.6


def wave_trajectories(V=28 / KMH, A=12 / KMH, P=150.0, c=-20 / KMH, headway=2.5, lanes=3, x_start=300.0,
                      t_first=-300.0, t_last=1100.0, x_end=560.0, h=0.1, sample=0.5):
    """Vehicles entering at x_start every ``headway`` s on each lane (lanes shifted by a third of it)
    and driving at the speed of the field v(x, t) = V + A sin(2 pi (t - x / c) / P): a speed wave of
    period P travelling at c (m/s, negative: upstream). Samples every ``sample`` s."""
    t_in = np.concatenate([np.arange(t_first, t_last, headway) + k * headway / lanes for k in range(lanes)])
    lane = np.repeat(np.arange(lanes), t_in.size // lanes)
    n = t_in.size
    xpos = np.full(n, np.nan)
    out = []
    every = int(round(sample / h))
    for i, t in enumerate(np.arange(t_first, t_last + 400.0, h)):
        new = np.isnan(xpos) & (t_in <= t) & (t_in > t - h)
        xpos[new] = x_start
        live = np.isfinite(xpos) & (xpos < x_end)
        if i % every == 0 and live.any():
            out.append((np.nonzero(live)[0], np.full(live.sum(), t), xpos[live].copy(), lane[live]))
        v = V + A * np.sin(2 * np.pi * (t - xpos[live] / c) / P)
        xpos[live] += v * h
    vid, tt, xx, ll = (np.concatenate(z) for z in zip(*out))
    return vid, tt, xx, ll


@pytest.fixture(scope="module")
def waves():
    return wave_trajectories()


def test_known_period_and_wave_speed(waves):
    s = realism_stats(*waves, RealismWindow(380.0, 460.0, 0.0, 1000.0))
    assert s["lanes"] == 3 and s["empty_share"] == 0.0
    assert s["period_s"] == pytest.approx(150.0, rel=0.05)
    assert s["period_median_s"] == pytest.approx(150.0, rel=0.05)
    assert s["wave_speed_kmh"] == pytest.approx(-20.0, rel=0.10)
    # the cell speed of a sinusoidal field: std A / sqrt(2) (cells average it a little)
    assert s["speed_std_kmh"] == pytest.approx(12 / math.sqrt(2), rel=0.12)
    # vehicles enter at one per 2.5 s per lane: that is the flow everywhere on average
    assert s["flow_veh_h_lane"] == pytest.approx(3600 / 2.5, rel=0.03)
    # space-mean speed = flow / density
    assert s["speed_kmh"] == pytest.approx(s["flow_veh_h_lane"] / s["density_veh_km_lane"], rel=1e-9)
    # share of time with V + A sin < 20 km/h: 0.5 - asin(8/12) / pi
    assert s["slow_share"] == pytest.approx(0.5 - math.asin(8 / 12) / math.pi, abs=0.06)
    assert 0.05 < s["fd_flow_cv"] < 1.0


def test_other_period_and_downstream_wave():
    tr = wave_trajectories(V=60 / KMH, A=10 / KMH, P=90.0, c=45 / KMH, headway=2.0, lanes=2)
    s = realism_stats(*tr, RealismWindow(380.0, 460.0, 0.0, 1000.0))
    assert s["period_s"] == pytest.approx(90.0, rel=0.05)
    assert s["wave_speed_kmh"] == pytest.approx(45.0, rel=0.12)  # positive: travelling downstream
    assert s["slow_share"] == 0.0


def test_series_helpers():
    dt = 5.0
    t = np.arange(0, 1000, dt)
    y = np.sin(2 * np.pi * t / 180.0) + 0.002 * t  # a trend is removed first
    assert acf_period([y], dt) == pytest.approx(180.0, rel=0.03)
    assert lag_of(np.sin(2 * np.pi * (t - 11.0) / 180.0), np.sin(2 * np.pi * t / 180.0), dt, 60.0) == \
        pytest.approx(11.0, abs=0.5)
    assert math.isnan(acf_period([np.ones_like(t)], dt))  # no oscillation: no period
    assert spectral_period([y], dt) == pytest.approx(180.0, rel=0.03)
    # two locations, two periods of equal power: the mean frequency's period, 1 / ((1/120 + 1/240) / 2) = 160 s
    y2 = [np.sin(2 * np.pi * t / 120.0), np.sin(2 * np.pi * t / 240.0)]
    assert spectral_period(y2, dt) == pytest.approx(160.0, rel=0.04)
    # white noise adds power at every period of the band, so it shortens the mean period, not lengthens it
    rng = np.random.default_rng(0)
    assert spectral_period([y + 0.3 * rng.standard_normal(t.size)], dt) < 180.0
    assert math.isnan(spectral_period([np.ones_like(t)], dt))
    assert math.isnan(spectral_period([], dt))
    with pytest.raises(ValueError, match="same length"):
        spectral_period([y, y[:-1]], dt)


def test_i80_period_is_stable_where_the_autocorrelation_peak_is_not():
    """Why ``period_s`` is the spectral mean period (docs/sumo.md, "The period statistic"): on the I-80
    window, either half of the record and any four of the six lanes give a mean period within 20 % of the
    whole window's (101 s), whereas the first autocorrelation peak (186 s) moves by
    more than a factor 1.5 between the halves."""
    from cosim.sumo.realism import I80_WINDOW, _read_i80

    _, tr = _read_i80(None)
    w = I80_WINDOW
    full = realism_stats(tr.vehicle_id, tr.t, tr.x, tr.lane, w)
    assert full["period_s"] == pytest.approx(101.0, abs=1.0)
    assert full["period_acf_s"] == pytest.approx(186.0, abs=1.0)
    halves = [realism_stats(tr.vehicle_id, tr.t, tr.x, tr.lane, RealismWindow(w.x0, w.x1, a, b, lanes=6))
              for a, b in ((1.0, 501.0), (501.0, 1001.0))]
    for h in halves:
        assert h["period_s"] == pytest.approx(full["period_s"], rel=0.2)
    acf = sorted(h["period_acf_s"] for h in halves)
    assert acf[1] / acf[0] > 1.5
    for lanes in ((1, 2, 3, 4), (2, 3, 4, 5), (3, 4, 5, 6)):
        m = np.isin(tr.lane, lanes)
        s = realism_stats(tr.vehicle_id[m], tr.t[m], tr.x[m], tr.lane[m], w)
        assert s["period_s"] == pytest.approx(full["period_s"], rel=0.2), lanes


def test_ratios_and_bad_window():
    assert ratios({k: 2.0 for k in RATIO_KEYS}, {k: 4.0 for k in RATIO_KEYS}) == {k: 0.5 for k in RATIO_KEYS}
    with pytest.raises(ValueError, match="whole cells"):
        RealismWindow(0.0, 30.0, 0.0, 100.0)
    with pytest.raises(ValueError, match="no vehicle"):
        realism_stats(np.zeros(1), np.zeros(1), np.full(1, 5000.0), np.zeros(1), RealismWindow(0, 80, 0, 100))


def test_spots_median(waves):
    vid, t, x, lane = waves
    # the field shifted so that the three spots of a 1000 m "segment" hold it: x + 0 m, + 200 m, - 200 m
    traj = {"vehicle_id": np.concatenate([vid, vid + 10**6, vid + 2 * 10**6]), "t": np.tile(t, 3),
            "x": np.concatenate([x - 120.0, x + 80.0, x + 280.0]), "lane": np.tile(lane, 3),
            "v": np.tile(28 / KMH + 12 / KMH * np.sin(2 * np.pi * (t + x / (20 / KMH)) / 150.0), 3)}
    s = trajectory_stats(traj, 1000.0, 1000.0)
    assert len(s["spots"]) == 3
    assert s["period_s"] == pytest.approx(150.0, rel=0.05)
    assert s["wave_speed_kmh"] == pytest.approx(-20.0, rel=0.10)


# ------------------------------------------------------------------------------------------ presets

def test_every_preset_round_trips_losslessly():
    from cosim.sumo.plant import SumoPlantConfig
    from cosim.sumo.scenarios import load_sumo_scenario, read_scenario, scenario_names

    names = scenario_names()
    assert {"sumo-ngsim", "sumo-strong-waves"} <= set(names)
    for name in names:
        cfg = load_sumo_scenario(name)
        d = cfg.to_dict()
        assert SumoPlantConfig.from_dict(json.loads(json.dumps(d))) == cfg
        assert json.loads(json.dumps(d)) == read_scenario(name)["config"]  # the file holds the full config


def test_strong_waves_is_the_original_default_plant():
    from cosim.sumo.plant import SumoPlantConfig
    from cosim.sumo.scenarios import load_sumo_scenario

    assert load_sumo_scenario("sumo-strong-waves") == SumoPlantConfig()


def test_scenario_errors_are_one_line(tmp_path):
    from cosim.sumo.plant import SumoPlantConfig
    from cosim.sumo.scenarios import load_sumo_scenario

    with pytest.raises(ValueError, match="not a preset"):
        load_sumo_scenario("no-such-scenario")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"config": {"warmup": 600.0, "bogus": 1}}))
    with pytest.raises(ValueError, match="unknown SUMO plant config key"):
        load_sumo_scenario(str(bad))
    with pytest.raises(ValueError, match="unknown vehicle type key"):
        SumoPlantConfig.from_dict({"demand": {"mix": {"car": {"speed": 3}}}})


# ------------------------------------------------------------------------------------------ CLI

@pytest.mark.parametrize("argv, needle", [
    (["--duration", "150"], "--duration"),
    (["--duration", "1010"], "--duration"),
    (["--seed", "-1"], "--seed"),
    (["--scenario", "nope"], "--scenario"),
    (["--seed", "1", "--seeds", "0-2"], "give one of them"),
    (["--seeds", "3-1"], "--seeds"),
    (["--seeds", "0,-1"], "--seeds"),
])
def test_cli_bad_input_exits_2_with_one_line(argv, needle, capsys):
    from cosim.cli import main

    assert main(["sumo-realism", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0]


def test_cli_json_keys(tmp_path, capsys):
    pytest.importorskip("libsumo")
    from cosim.cli import main

    assert main(["sumo-realism", "--scenario", "sumo-ngsim", "--seed", "0", "--duration", "200", "--json", "--out", str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep["ratios"]) == set(RATIO_KEYS)
    assert set(rep["targets"]) == set(TARGETS) and isinstance(rep["all_within_targets"], bool)
    assert {"i80", "sumo", "scenario", "seed", "duration_s", "all_within_20pct"} <= set(rep)
    assert rep["scenario"] == "sumo-ngsim" and len(rep["sumo"]["spots"]) == 3
    assert rep["i80"]["density_veh_km_lane"] == pytest.approx(46.9, abs=0.1)
    assert json.loads((tmp_path / "realism.json").read_text())["ratios"] == rep["ratios"]


def test_cli_several_seeds_give_medians_and_their_spread(tmp_path, capsys):
    pytest.importorskip("libsumo")
    from cosim.cli import main

    assert main(["sumo-realism", "--seeds", "0,1", "--duration", "200", "--scenario", "sumo-ngsim-idm", "--json",
                 "--out", str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["seeds"] == [0, 1] and rep["complete"] and [p["seed"] for p in rep["per_seed"]] == [0, 1]
    for k in STAT_KEYS:
        vals = [p["ratios"][k] for p in rep["per_seed"]]
        sp = rep["spread"][k]
        assert sp["min"] == min(vals) and sp["max"] == max(vals)
        assert rep["ratios"][k] == pytest.approx(sum(vals) / 2)  # the median of two
        assert sp["in_range"] == sum(0.8 <= v <= 1.25 for v in vals)
    assert rep["seeds_all_within_20pct"] <= 2
    # two seeds give no interval of the median (strict JSON: null), so no target verdict
    assert all(rep["spread"][k]["median_ci95"] == [None, None] for k in STAT_KEYS) and rep["target_confidence"] == {}
    assert json.loads((tmp_path / "realism.json").read_text())["ratios"] == rep["ratios"]


@pytest.mark.slow
def test_default_scenario_matches_i80_where_docs_say_it_does():
    """The documented run of sumo-ngsim (seed 0, 1000 s after the warm-up) against the covered I-80 window
    (docs/sumo.md, "The I-80 window"): density, speed and the flow spread within +-20 % of I-80, and the
    segment end congested (the meter controls the outflow). NOT within +-20 %: the flow (0.79), the slow
    share (1.51), the period (0.65 since the period is the spectral mean period, "The period statistic")
    and the wave speed (2.17, about 2 x too fast); the speed std sits at the band's edge (1.2498) and is
    not asserted."""
    pytest.importorskip("libsumo")
    from cosim.sumo.realism import i80_stats, sumo_stats
    from cosim.sumo.scenarios import load_sumo_scenario

    s = sumo_stats(load_sumo_scenario("sumo-ngsim"), seed=0, T=1000.0)
    r = ratios(s, i80_stats())
    assert r["period_s"] == pytest.approx(0.6469, abs=1e-4)
    for k in ("density_veh_km_lane", "speed_kmh", "fd_flow_cv"):
        assert 0.8 <= r[k] <= 1.25, (k, r[k])
    for k in ("flow_veh_h_lane", "slow_share", "period_s", "wave_speed_kmh"):  # the documented misses: a change that fixes them must update the docs
        assert not 0.8 <= r[k] <= 1.25, (k, r[k])
    assert s["end_speed_kmh"] < 40.0


@pytest.mark.slow
def test_four_lane_scenario_matches_i80_where_docs_say_it_does():
    """The documented seed 0 of sumo-ngsim-4l against the covered I-80 window (docs/sumo.md, "The I-80
    window"): density, speed, speed std, wave speed and flow spread within +-20 % of I-80; the flow (0.79),
    the slow share and the period not; the segment end congested."""
    pytest.importorskip("libsumo")
    from cosim.sumo.realism import i80_stats, sumo_stats
    from cosim.sumo.scenarios import load_sumo_scenario

    s = sumo_stats(load_sumo_scenario("sumo-ngsim-4l"), seed=0, T=1000.0)
    r = ratios(s, i80_stats())
    for k in ("density_veh_km_lane", "speed_kmh", "speed_std_kmh", "wave_speed_kmh", "fd_flow_cv"):
        assert 0.8 <= r[k] <= 1.25, (k, r[k])
    for k in ("flow_veh_h_lane", "slow_share", "period_s"):
        assert not 0.8 <= r[k] <= 1.25, (k, r[k])
    assert s["end_speed_kmh"] < 40.0


@pytest.mark.slow
def test_dense_scenario_reproduces_its_search_run():
    """sumo-ngsim-4l-dense, a plant close to I-80 against the covered window (docs/sumo.md, "The I-80
    window": 6 of 8 ten-seed medians in range): its seed 0 is the search's run of its candidate
    (cosim/sumo/presets/sumo-ngsim-4l-dense_search.json, the same metering rate), with density, flow, speed,
    speed std, slow share and wave speed within +-20 % of I-80 and the period and the flow spread not."""
    r = _seed0_is_the_search_run("sumo-ngsim-4l-dense", {
        "density_veh_km_lane": 0.8501, "flow_veh_h_lane": 0.8288, "speed_kmh": 0.975, "speed_std_kmh": 1.0658,
        "slow_share": 1.0213, "period_s": 0.6260, "wave_speed_kmh": 1.0614, "fd_flow_cv": 0.7597})
    for k in ("density_veh_km_lane", "flow_veh_h_lane", "speed_kmh", "speed_std_kmh", "slow_share", "wave_speed_kmh"):
        assert 0.8 <= r[k] <= 1.25, (k, r[k])
    for k in ("period_s", "fd_flow_cv"):
        assert not 0.8 <= r[k] <= 1.25, (k, r[k])


def _seed0_is_the_search_run(name: str, searched: dict) -> dict:
    """Seed 0 of preset ``name`` against I-80: every ratio equal to the search log's (4 decimals) and the
    segment end congested; returns the ratios."""
    pytest.importorskip("libsumo")
    from cosim.sumo.realism import i80_stats, sumo_stats
    from cosim.sumo.scenarios import load_sumo_scenario

    s = sumo_stats(load_sumo_scenario(name), seed=0, T=1000.0)
    r = ratios(s, i80_stats())
    for k, v in searched.items():
        assert r[k] == pytest.approx(v, abs=1e-4), k
    assert s["end_speed_kmh"] < 40.0
    return r


@pytest.mark.slow
def test_i80_scenario_reproduces_its_search_run():
    """sumo-ngsim-i80 (W99 drivers; all eight 20-seed medians in [0.8, 1.25]): its seed 0 is the search's run of
    its candidate (cosim/sumo/presets/sumo-ngsim-i80_search.json, the same metering rate). One seed is not the
    medians: on seed 0 the slow share (1.68) is out, the other seven in; the segment end congested."""
    _seed0_is_the_search_run("sumo-ngsim-i80", {
        "density_veh_km_lane": 0.8652, "flow_veh_h_lane": 0.8263, "speed_kmh": 0.955, "speed_std_kmh": 1.1136,
        "slow_share": 1.6809, "period_s": 0.8232, "wave_speed_kmh": 1.0632, "fd_flow_cv": 0.8914})


@pytest.mark.slow
def test_default_realism_command_meets_every_target_and_reproduces_the_stored_reports(tmp_path, capsys):
    """The realism check as a user runs it: `cosim sumo-realism --json` on the default scenario
    sumo-ngsim-idm-hier (IDM drivers drawn for every run from the population estimated hierarchically on the
    I-80 pairs; medians over seeds 0-19) meets every target with the stored report's medians
    (docs/results.md, "Do the SUMO drivers behave like real ones?"). The command resumes from the stored
    report with seed 0 taken out, so seed 0 is simulated again (about 3 minutes for all 20 on 2 cores) and
    must give the stored row. The stored held-out reports meet every target on seeds 200-219 and 300-339 and
    miss the slow share and the period on seeds 100-119."""
    pytest.importorskip("libsumo")
    from pathlib import Path

    from cosim.cli import main
    from cosim.sumo.scenarios import DEFAULT_SCENARIO

    res = Path(__file__).resolve().parents[1] / "bench" / "results"
    reports = {s: json.loads((res / f"realism-sumo-ngsim-idm-hier-seeds{s}.json").read_text())
               for s in ("0-19", "100-119", "200-219", "300-339")}
    stored = reports["0-19"]
    (tmp_path / "realism.json").write_text(json.dumps({**stored, "per_seed": [p for p in stored["per_seed"] if p["seed"]]}))
    assert main(["sumo-realism", "--json", "--out", str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["scenario"] == DEFAULT_SCENARIO == "sumo-ngsim-idm-hier" and rep["seeds"] == list(range(20))
    assert rep["complete"] and rep["all_within_targets"] is True
    assert all(t["pass"] for t in rep["targets"].values())
    assert all(0.85 <= rep["ratios"][k] <= 1.18 for k in STAT_KEYS)
    assert rep["sumo"]["collisions_per_100_veh_km"] == 0.0 and rep["sumo"]["emergency_braking_per_100_veh_km"] <= 1.0
    again, want0 = rep["per_seed"][0], stored["per_seed"][0]
    assert again["seed"] == want0["seed"] == 0
    for k, want in want0["ratios"].items():
        assert again["ratios"][k] == (None if want is None else pytest.approx(want, abs=1e-9)), k
    for k, want in stored["ratios"].items():
        assert rep["ratios"][k] == (None if want is None else pytest.approx(want, abs=1e-9)), k
    for s, missed in (("0-19", []), ("100-119", ["period_s", "slow_share"]), ("200-219", []), ("300-339", [])):
        r = reports[s]
        assert r["complete"] and sorted(k for k, t in r["targets"].items() if not t["pass"]) == missed, s
        assert r["sumo"]["collisions_per_100_veh_km"] == 0.0


@pytest.mark.slow
def test_mixed_fit_drivers_preset_reproduces_its_report():
    """sumo-ngsim-idm-mixed (IDM drivers fitted with the mixed measure, docs/results.md "Drivers fitted on
    spacing and speed"): seed 0 of `cosim sumo-realism` is the stored report's seed 0, and the stored
    20-seed medians miss density and flow alone (1.20 x I-80), every braking and acceleration target met."""
    pytest.importorskip("libsumo")
    from pathlib import Path

    from cosim.sumo.realism import i80_stats, sumo_stats
    from cosim.sumo.scenarios import load_sumo_scenario

    res = Path(__file__).resolve().parents[1] / "bench" / "results"
    stored = json.loads((res / "realism-sumo-ngsim-idm-mixed-20seeds.json").read_text())
    first = next(p for p in stored["per_seed"] if p["seed"] == 0)
    r = ratios(sumo_stats(load_sumo_scenario("sumo-ngsim-idm-mixed"), seed=0, T=1000.0), i80_stats())
    for k, want in first["ratios"].items():  # null in the file: no ratio (I-80 has none above 4.5 m/s^2)
        assert math.isnan(r[k]) if want is None else r[k] == pytest.approx(want, abs=1e-9), k
    for rep in (stored, json.loads((res / "realism-sumo-ngsim-idm-mixed-seeds100-119.json").read_text())):
        failing = sorted(k for k, t in rep["targets"].items() if not t["pass"])
        assert failing == ["density_veh_km_lane", "flow_veh_h_lane"], failing
        assert 1.18 < rep["ratios"]["density_veh_km_lane"] < 1.21 and 0.85 < rep["ratios"]["acc_std_m_s2"] < 1.0


@pytest.mark.slow
def test_hov_lane_preset_reproduces_its_reports_over_draws_of_its_drivers():
    """sumo-ngsim-idm-hov (the site's HOV lane beside four general lanes, every run with its own draw of the
    mixed-fit drivers; docs/results.md, "A plant with the site's HOV lane"): seed 0 of `cosim sumo-realism` is
    the stored report's seed 0 (draw seed 1000); the stored 20-seed reports on the development seeds 0-19 and
    the held-out seeds 200-219 meet every target, the one on the held-out seeds 100-119 every one but the
    acceleration std (0.75)."""
    pytest.importorskip("libsumo")
    from pathlib import Path

    from cosim.sumo.realism import i80_stats, sumo_stats
    from cosim.sumo.scenarios import load_sumo_scenario

    res = Path(__file__).resolve().parents[1] / "bench" / "results"
    stored = json.loads((res / "realism-sumo-ngsim-idm-hov-20seeds.json").read_text())
    first = next(p for p in stored["per_seed"] if p["seed"] == 0)
    cfg = load_sumo_scenario("sumo-ngsim-idm-hov")
    assert cfg.driver_draw is not None and cfg.network.hov_lanes == 1 and cfg.demand.mix.hov_share == 0.17
    r = ratios(sumo_stats(cfg, seed=0, T=1000.0), i80_stats())
    for k, want in first["ratios"].items():
        assert math.isnan(r[k]) if want is None else r[k] == pytest.approx(want, abs=1e-9), k
    held = json.loads((res / "realism-sumo-ngsim-idm-hov-seeds100-119.json").read_text())
    other = json.loads((res / "realism-sumo-ngsim-idm-hov-seeds200-219.json").read_text())
    for rep, missed in ((stored, []), (held, ["acc_std_m_s2"]), (other, [])):
        assert sorted(k for k, t in rep["targets"].items() if not t["pass"]) == missed
        assert rep["sumo"]["collisions_per_100_veh_km"] == 0.0
    assert stored["all_within_targets"] and held["ratios"]["acc_std_m_s2"] == pytest.approx(0.750, abs=1e-3)


@pytest.mark.parametrize("name", ["sumo-ngsim", "sumo-ngsim-4l", "sumo-ngsim-4l-dense", "sumo-ngsim-i80", "sumo-ngsim-idm",
                                  "sumo-ngsim-idm-mixed", "sumo-ngsim-idm-hov", "sumo-ngsim-idm-hier"])
def test_ngsim_open_loop_meters_inside_the_range_above_the_ramp_demand(name):
    """The open loop (the warm-up command q_out = C - r) meters at a rate r in the interior of [r_min,
    r_max], above the constant ramp demand, so that the ramp queue stays bounded and a controller can move
    the outflow both ways (docs/sumo.md, Realism)."""
    from cosim.sumo.scenarios import load_sumo_scenario

    cfg = load_sumo_scenario(name)
    m, ramp = cfg.meter, cfg.demand.ramp
    r = m.rate(cfg.q_warmup)
    assert m.r_min < r < m.r_max
    assert r == pytest.approx(m.capacity - cfg.q_warmup)
    assert ramp.base == ramp.high and ramp.base < r
    lo, hi = m.outflow_range()
    assert lo < cfg.q_warmup < hi


def test_the_i80_window_is_covered_by_the_trajectories():
    """Edie's totals need the whole window observed: every trajectory of the I-80 extract seen inside
    I80_WINDOW begins by its upstream end and (99 %) runs past its downstream end; a window
    380-460 m would not be (its last 15 m are past the end of nearly every trajectory)."""
    from cosim.sumo.realism import I80_WINDOW, i80_coverage

    c = i80_coverage()
    assert c["vehicles"] > 2000 and c["share_from_x0"] == 1.0 and c["share_to_x1"] >= 0.99
    old = i80_coverage(window=RealismWindow(380.0, 460.0, I80_WINDOW.t0, I80_WINDOW.t1))
    assert old["share_to_x1"] < 0.01 and old["share_from_x0"] < 0.95


def _fake_stats(calls):
    """A stand-in for sumo_stats: seed-dependent statistics, no SUMO; records the seeds it ran."""
    def fake(config, seed=0, T=1000.0, **kw):
        if seed == 13 and calls.get("interrupt"):
            raise KeyboardInterrupt
        calls.setdefault("seeds", []).append(seed)
        return {k: 1.0 + 0.01 * seed for k in SEED_KEYS}
    return fake


def test_cli_defaults_to_twenty_seeds_resumes_and_says_what_ctrl_c_kept(tmp_path, monkeypatch, capsys):
    """`cosim sumo-realism` without --seed / --seeds reports the medians over seeds 0-19 (one seed says little);
    a rerun with the same --out reuses the seeds realism.json holds; Ctrl-C exits 130 naming what was kept."""
    import cosim.study.sumo_realism as realism_study
    from cosim.cli import main

    calls: dict = {}
    monkeypatch.setattr(realism_study, "sumo_stats", _fake_stats(calls))
    out = tmp_path / "r"
    calls["interrupt"] = True
    assert main(["sumo-realism", "--workers", "1", "--json", "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert "interrupted; 13 of 20 seeds kept in" in err and str(out / "realism.json") in err
    kept = json.loads((out / "realism.json").read_text())
    assert kept["seeds"] == list(range(13)) and not kept["complete"]
    calls.clear()
    assert main(["sumo-realism", "--workers", "2", "--json", "--out", str(out)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert sorted(calls["seeds"]) == list(range(13, 20))  # only the missing seeds ran
    assert rep["seeds"] == list(range(20)) and rep["complete"]
    for k in STAT_KEYS:
        assert rep["ratios"][k] == pytest.approx(float(np.median([p["ratios"][k] for p in rep["per_seed"]])))
    assert rep["per_seed"][5]["sumo"]["period_s"] == pytest.approx(1.05)
    # one seed on request; a changed duration does not reuse the file's seeds
    calls.clear()
    assert main(["sumo-realism", "--seeds", "0-1", "--duration", "200", "--json", "--out", str(out)]) == 0
    assert sorted(calls["seeds"]) == [0, 1]
    assert main(["sumo-realism", "--workers", "0"]) == 2
    assert "--workers 0" in capsys.readouterr().err
