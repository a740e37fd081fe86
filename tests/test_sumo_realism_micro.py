"""The microscopic realism statistics (cosim.sumo.realism: deceleration shares, acceleration std, congested
time headways, lane changes, event rates) on synthetic trajectories with known values, the targets, and
their values on the shipped I-80 extract."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cosim.sumo.realism import (EVENT_KEYS, MICRO_KEYS, RATIO_KEYS, SEED_KEYS, STAT_KEYS, TARGETS, RealismWindow,
                                check_targets, event_rates, realism_stats, seed_summary)

WINDOW = RealismWindow(0.0, 400.0, 0.0, 100.0, dx=20.0, dt=5.0)
RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"


def platoon(n=10, lanes=2, v0=10.0, gap=25.0, dt=0.1, T=100.0, x_first=-200.0, brake=None):
    """n vehicles per lane at speed v0 (m/s), ``gap`` m apart (front to front), lanes offset by gap / 2,
    sampled every dt s over [0, T]. brake: (vehicle, start s, duration s, deceleration m/s^2) of one
    vehicle that brakes at that rate and then holds its lower speed (vehicle 0 is lane 0's front vehicle;
    its followers keep their speed: only the speeds matter where it brakes). Returns vid, t, x, v, lane."""
    t = np.round(np.arange(0.0, T + 1e-9, dt), 6)
    rows = []
    for ln in range(lanes):
        for k in range(n):
            i = ln * n + k
            x0 = x_first - k * gap + ln * gap / 2
            v = np.full(t.size, v0)
            if brake is not None and brake[0] == i:
                _, t_b, d_b, a_b = brake
                v = v0 - a_b * np.clip(t - t_b, 0.0, d_b)
            x = x0 + np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * dt)])
            rows.append((np.full(t.size, i), t, x, v, np.full(t.size, ln)))
    return tuple(np.concatenate(c) for c in zip(*rows))


def _pairs_inside(vid, t, x, w=WINDOW, lag=1.0):
    """The 1 s sample pairs of the brute-force definition: same vehicle, both samples in the window."""
    inside = (x >= w.x0) & (x < w.x1) & (t >= w.t0) & (t <= w.t1)
    n = 0
    for i in np.unique(vid):
        m = vid == i
        tt, ins = t[m], inside[m]
        later = {round(a, 6): b for a, b in zip(tt, ins)}
        n += sum(1 for a, b in zip(tt, ins) if b and later.get(round(a + lag, 6), False))
    return n


def test_one_vehicle_braking_at_2_5_for_4_s_gives_its_share():
    # vehicle 0 (lane 0's leader) brakes at 2.5 m/s^2 from t = 20 s to 24 s, from 20 to 10 m/s
    vid, t, x, v, lane = platoon(v0=20.0, gap=40.0, x_first=-100.0, brake=(0, 20.0, 4.0, 2.5))
    s = realism_stats(vid, t, x, lane, WINDOW, v=v)
    # its 1 s speed differences are -2.5 m/s^2 for the pairs starting in [20, 23] s (31 samples at 0.1 s) and
    # -2.5 (t0 - 19) or -2.5 (24 - t0) for t0 in (19, 20) and (23, 24): 0.1 to 0.9 of 2.5, harder than 2 m/s^2
    # for 19.9 and 23.1 only (19.8 and 23.2 give 2.0, up to rounding: +-2 samples)
    m = vid == 0
    inside = (x[m] >= 0) & (x[m] < 400)
    assert inside[(t[m] >= 19.0) & (t[m] <= 25.0)].all()  # the braking happens inside the window
    n_pairs = _pairs_inside(vid, t, x)
    assert s["acc_samples"] == n_pairs
    assert s["decel_gt2_share"] == pytest.approx((31 + 2) / n_pairs, abs=2.5 / n_pairs)
    assert s["decel_gt3_share"] == 0.0 and s["decel_gt4_5_share"] == 0.0
    a_all = np.zeros(n_pairs)
    a_all[:31] = -2.5
    a_all[31:49] = -2.5 * np.r_[np.arange(1, 10), np.arange(1, 10)] / 10
    assert s["acc_std_m_s2"] == pytest.approx(float(np.std(a_all)), rel=1e-6)


def test_harder_braking_counts_in_the_higher_shares_and_constant_speed_in_none():
    vid, t, x, v, lane = platoon(v0=20.0, gap=40.0, x_first=-100.0, brake=(0, 20.0, 3.0, 5.0))
    s = realism_stats(vid, t, x, lane, WINDOW, v=v)
    n = s["acc_samples"]
    # -5 m/s^2 for the pairs starting in [20, 22] s (21), the ramps 0.5 to 4.5 (4.5 at 19.9 and 22.1: +-2)
    assert s["decel_gt4_5_share"] == pytest.approx(21 / n, abs=2.5 / n)
    assert s["decel_gt3_share"] > s["decel_gt4_5_share"] and s["decel_gt2_share"] > s["decel_gt3_share"]
    flat = realism_stats(*platoon()[:3], platoon()[4], WINDOW, v=platoon()[3])
    assert flat["decel_gt2_share"] == 0.0 and flat["acc_std_m_s2"] == pytest.approx(0.0, abs=1e-12)


def test_a_vehicle_leaving_the_window_within_the_second_is_not_sampled():
    # one vehicle at 20 m/s passes the 400 m window in 20 s: the pairs are the samples of its first 19 s inside
    vid, t, x, v, lane = platoon(n=1, lanes=1, v0=20.0, x_first=-100.0)
    s = realism_stats(vid, t, x, lane, WINDOW, v=v)
    assert s["acc_samples"] == _pairs_inside(vid, t, x) == pytest.approx(190, abs=2)


def test_congested_headway_is_spacing_over_speed():
    # 10 m/s (36 km/h, congested), 25 m apart: every follower 2.5 s behind its leader, the lane's leader has none
    vid, t, x, v, lane = platoon(v0=10.0, gap=25.0)
    s = realism_stats(vid, t, x, lane, WINDOW, v=v)
    assert s["headway_median_s"] == pytest.approx(2.5, rel=1e-9)
    assert s["headway_p15_s"] == pytest.approx(2.5, rel=1e-9)
    # free flow (72 km/h, above 60 km/h) has no congested sample; a standing queue (below 1 m/s) neither
    free = platoon(v0=20.0, gap=50.0)
    assert realism_stats(*free[:3], free[4], WINDOW, v=free[3])["headway_samples"] == 0
    assert np.isnan(realism_stats(*free[:3], free[4], WINDOW, v=free[3])["headway_median_s"])


def test_headway_quantiles_of_two_lanes():
    # lane 0 at 10 m/s 20 m apart (2.0 s), lane 1 at 10 m/s 40 m apart (4.0 s): lane 0 holds about two thirds
    # of the follower samples in the window, so both quantiles are 2.0 s; lane 1 alone gives 4.0 s
    a = platoon(n=40, lanes=1, v0=10.0, gap=20.0)
    b = platoon(n=20, lanes=1, v0=10.0, gap=40.0)
    b = (b[0] + 100, *b[1:4], b[4] + 1)
    vid, t, x, v, lane = (np.concatenate(z) for z in zip(a, b))
    s = realism_stats(vid, t, x, lane, WINDOW, v=v)
    assert s["headway_p15_s"] == pytest.approx(2.0) and s["headway_median_s"] == pytest.approx(2.0)
    one = realism_stats(*b[:3], b[4], WINDOW, v=b[3])
    assert one["headway_p15_s"] == pytest.approx(4.0) and one["headway_median_s"] == pytest.approx(4.0)


def test_lane_changes_per_vehicle_km():
    # 20 vehicles at 10 m/s through the 400 m window over 100 s; four of them change lane once inside it
    vid, t, x, v, lane = platoon(v0=10.0, gap=25.0)
    lane = lane.copy()
    for i in (1, 3, 12, 14):
        m = (vid == i) & (t >= 50.0)
        lane[m] = 1 - lane[m]
    s = realism_stats(vid, t, x, lane, WINDOW, v=v)
    inside = (x >= 0) & (x < 400)
    for i in (1, 3, 12, 14):  # each change happens inside the window
        assert inside[(vid == i) & (np.abs(t - 50.0) < 0.06)].all()
    km = float(np.sum(v[inside] * 0.1)) / 1000.0  # the distance travelled in the window (samples every 0.1 s)
    assert s["lane_changes_per_veh_km"] == pytest.approx(4 / km, rel=0.01)


def test_no_speeds_no_micro_statistics():
    vid, t, x, v, lane = platoon()
    s = realism_stats(vid, t, x, lane, WINDOW)
    assert all(np.isnan(s[k]) for k in MICRO_KEYS) and s["acc_samples"] == 0


def test_event_rates_per_100_vehicle_km_of_the_network():
    r = event_rates({"emergency_braking": 30, "collisions": 1, "ttd_net": 3_000_000.0})
    assert r["emergency_braking_per_100_veh_km"] == pytest.approx(1.0)
    assert r["collisions_per_100_veh_km"] == pytest.approx(1 / 30)
    assert np.isnan(event_rates({"emergency_braking": 1, "collisions": 0, "ttd_net": float("nan")})[EVENT_KEYS[0]])


def _stats(ratio=1.0, **sumo):
    base = {"decel_gt4_5_share": 0.0, "collisions_per_100_veh_km": 0.0, "emergency_braking_per_100_veh_km": 0.5}
    return {k: ratio for k in RATIO_KEYS}, {**base, **sumo}


def test_targets_pass_and_fail():
    assert set(TARGETS) == {*STAT_KEYS, "decel_gt2_share", "decel_gt3_share", "decel_gt4_5_share", "acc_std_m_s2",
                            *EVENT_KEYS}
    ok = check_targets(*_stats())
    assert ok["all_within_targets"] and all(t["pass"] for t in ok["targets"].values())
    r, s = _stats()
    r["speed_kmh"] = 1.19  # the eight: [0.85, 1.18]
    assert not check_targets(r, s)["targets"]["speed_kmh"]["pass"] and not check_targets(r, s)["all_within_targets"]
    r, s = _stats()
    r["decel_gt2_share"], r["decel_gt3_share"] = 2.0, 0.5  # the band's edges pass
    assert check_targets(r, s)["all_within_targets"]
    r["decel_gt3_share"] = 0.49
    assert not check_targets(r, s)["targets"]["decel_gt3_share"]["pass"]
    r, s = _stats()
    r["acc_std_m_s2"] = 1.26
    assert not check_targets(r, s)["targets"]["acc_std_m_s2"]["pass"]
    for k, bad in (("decel_gt4_5_share", 0.0006), ("collisions_per_100_veh_km", 0.01),
                   ("emergency_braking_per_100_veh_km", 1.01), ("emergency_braking_per_100_veh_km", float("nan"))):
        out = check_targets(*_stats(**{k: bad}))
        assert not out["targets"][k]["pass"] and not out["all_within_targets"], k
    r, s = _stats()
    r["headway_median_s"] = r["lane_changes_per_veh_km"] = 5.0  # no target: no effect
    assert check_targets(r, s)["all_within_targets"]


def test_seed_summary_medians_and_pooled_events():
    rows = [{**{k: float(i) for k in SEED_KEYS}, "emergency_braking": eb, "collisions": 0.0, "veh_km_net": km}
            for i, (eb, km) in enumerate([(0.0, 1000.0), (0.0, 1000.0), (30.0, 1000.0)])]
    s = seed_summary(rows)
    assert s["decel_gt2_share"] == 1.0 and s["speed_kmh"] == 1.0
    assert s["emergency_braking_per_100_veh_km"] == pytest.approx(1.0)  # 30 in 3000 veh-km (the median would be 0)
    assert s["collisions_per_100_veh_km"] == 0.0 and s["veh_km_net"] == 3000.0


# ------------------------------------------------------------------------------------------ I-80

@pytest.fixture(scope="module")
def i80():
    from cosim.sumo.realism import i80_stats

    return i80_stats()


def test_stored_reports_hold_the_i80_statistics_any_clone_computes(i80):
    """The I-80 statistics name the shipped file by its path in the repository, so a realism report made in
    one clone is resumed in another (cosim sumo-realism reuses seeds only under the same I-80 statistics)."""
    assert i80["source"] == "data/ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"
    stored = json.loads((RESULTS / "realism-sumo-ngsim-idm-hier-seeds0-19.json").read_text())["i80"]
    assert json.loads(json.dumps(i80)) == stored


def test_i80_microscopic_statistics(i80):
    """On the I-80 window (383-443 m, 1-1001 s): 0.46 % of the vehicle-time decelerating harder than 2 m/s^2,
    0.029 % harder than 3, none harder than 4.5, acceleration std 0.554 m/s^2 (on every 1 s pair of the whole
    record, i.e. without the window: 0.434 %, 0.027 %, 0 and 0.558, ``test_i80_whole_record``); congested
    headways median 2.37 s, 15th percentile 1.64 s; 0.59 lane changes per veh-km; no events known."""
    assert i80["decel_gt2_share"] == pytest.approx(0.004606, abs=2e-6)
    assert i80["decel_gt3_share"] == pytest.approx(0.0002874, abs=2e-7)
    assert i80["decel_gt4_5_share"] == 0.0
    assert i80["acc_std_m_s2"] == pytest.approx(0.5542, abs=1e-4)
    assert i80["headway_median_s"] == pytest.approx(2.365, abs=1e-3)
    assert i80["headway_p15_s"] == pytest.approx(1.641, abs=1e-3)
    assert i80["lane_changes_per_veh_km"] == pytest.approx(0.592, abs=1e-3)
    assert i80["acc_samples"] == 146115
    assert all(i80[k] is None for k in EVENT_KEYS)


def test_i80_whole_record_and_speed_position_redundancy():
    """v_Vel of the Coifman-Li extract is consistent with the positions: the 1 s central difference of
    Local_Y matches the mean v_Vel over that second to 0.07 m/s rms, and the accelerations from the two
    agree to 0.07 m/s^2 rms; the shares from v_Vel over the whole record are the figures quoted for it."""
    from cosim.sumo.realism import _read_i80, accelerations

    _, tr = _read_i80(None)
    vid, t, x, v = tr.vehicle_id, tr.t, tr.x, tr.v
    a = accelerations(vid, t, v, np.ones(t.size, bool))
    assert a.size == 192023
    assert np.mean(a < -2) == pytest.approx(0.00434, abs=1e-5)
    assert np.mean(a < -3) == pytest.approx(0.000271, abs=1e-6)
    assert np.mean(a < -4.5) == 0.0 and np.std(a) == pytest.approx(0.558, abs=1e-3)
    assert np.allclose(np.diff(t)[vid[1:] == vid[:-1]], 0.1)  # sorted by vehicle, every 0.1 s
    k = np.flatnonzero(vid[10:] == vid[:-10])  # samples k .. k + 10 of one vehicle: one second
    c = np.r_[0.0, np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.1)]  # the speeds' trapezoid integral
    drive = (c[k + 10] - c[k]) / 1.0
    v_pos = (x[k + 10] - x[k]) / 1.0
    assert np.sqrt(np.mean((v_pos - drive) ** 2)) == pytest.approx(0.07, abs=0.02)


# ------------------------------------------------------------------------------------------ SUMO and the CLI

def test_network_distance_covers_the_segment(tmp_path):
    """ttd_net (SUMO's summary output: running vehicles x mean speed per step) is the network's distance:
    above the segment's, and at most what the mainline and ramp vehicles can drive on the network."""
    pytest.importorskip("libsumo")
    from cosim.sumo.runner import run_sumo_isolated
    from cosim.sumo.scenarios import load_sumo_scenario
    from models.control import ConstantOutflow

    cfg = load_sumo_scenario("sumo-ngsim-i80")
    out = run_sumo_isolated(cfg, ConstantOutflow(cfg.q_warmup), T=200.0, dt=20.0, seed=0)
    tot = out.extras["totals"]
    assert tot["ttd_seg"] < tot["ttd_net"] < tot["tts_net"] * cfg.network.speed_mainline * 1.2
    # the segment is 1000 m of the 2150 m mainline route (buffer 500, segment, 150 + 500 m beyond)
    assert 0.3 < tot["ttd_seg"] / tot["ttd_net"] < 0.6
    r = event_rates(tot)
    assert r["veh_km_net"] == pytest.approx(tot["ttd_net"] / 1000.0)


def test_resume_needs_the_same_statistics(tmp_path, monkeypatch, capsys):
    """A realism.json written without the current statistics list (an older report) is not reused."""
    import cosim.study.sumo_realism as realism_study
    from cosim.cli import main

    seeds = []

    def fake(config, seed=0, T=1000.0, **kw):
        seeds.append(seed)
        return {k: 1.0 + 0.01 * seed for k in SEED_KEYS}

    monkeypatch.setattr(realism_study, "sumo_stats", fake)
    assert main(["sumo-realism", "--seeds", "0-1", "--workers", "1", "--json", "--out", str(tmp_path)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert {"targets", "all_within_targets", "all_within_20pct", "sumo", "statistics"} <= set(rep)
    assert set(rep["sumo"]) >= {*RATIO_KEYS, *EVENT_KEYS} and set(rep["i80"]) >= {*MICRO_KEYS, *EVENT_KEYS}
    seeds.clear()
    assert main(["sumo-realism", "--seeds", "0-1", "--workers", "1", "--json", "--out", str(tmp_path)]) == 0
    assert seeds == []  # reused
    old = json.loads((tmp_path / "realism.json").read_text())
    old.pop("statistics")
    (tmp_path / "realism.json").write_text(json.dumps(old))
    assert main(["sumo-realism", "--seeds", "0-1", "--workers", "1", "--json", "--out", str(tmp_path)]) == 0
    assert sorted(seeds) == [0, 1]
    capsys.readouterr()
    assert main(["sumo-realism", "--seeds", "0-1", "--workers", "1", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "decel_gt2_share" in text and "all targets met: False" in text


def test_accelerations_by_speed_band_on_known_samples():
    """One vehicle at a constant 2 m/s, one braking at 3 m/s^2 from 11 m/s: every lagged pair lands in the
    band of its mean speed, with its share, spread and hard-braking share."""
    from cosim.sumo.realism import accelerations, accelerations_with_speed, speed_bands

    t1 = np.arange(0.0, 2.01, 0.5)
    vid = np.r_[np.zeros(t1.size, int), np.ones(t1.size, int)]
    t = np.r_[t1, t1]
    v = np.r_[np.full(t1.size, 2.0), 11.0 - 3.0 * t1]
    inside = np.ones(t.size, bool)
    a, s = accelerations_with_speed(vid, t, v, inside)
    assert np.array_equal(np.sort(a), np.sort(accelerations(vid, t, v, inside)))
    bands = speed_bands(a, s)
    assert [(b["v_lo_m_s"], b["v_hi_m_s"], b["samples"]) for b in bands] == [(0.0, 4.0, 3), (4.0, 8.0, 1),
                                                                           (8.0, 12.0, 2), (12.0, None, 0)]
    assert [b["share"] for b in bands] == pytest.approx([0.5, 1 / 6, 1 / 3, 0.0])
    assert bands[0]["acc_std_m_s2"] == 0.0 and bands[0]["decel_gt2_share"] == 0.0
    assert bands[2]["acc_std_m_s2"] == pytest.approx(0.0) and bands[2]["decel_gt2_share"] == 1.0
    assert np.isnan(bands[1]["acc_std_m_s2"]) and bands[1]["decel_gt2_share"] == 1.0  # one sample: no spread
    assert np.isnan(bands[3]["acc_std_m_s2"]) and np.isnan(bands[3]["decel_gt2_share"])


def test_i80_accelerations_spread_most_in_the_queue():
    """The shipped I-80 window: the spread is largest below 8 m/s (the waves' cores), as docs/results.md says."""
    from cosim.sumo.realism import I80_WINDOW, _read_i80, accelerations_with_speed, speed_bands

    _, tr = _read_i80(None)
    inside = I80_WINDOW.contains(tr.x, tr.t)
    bands = speed_bands(*accelerations_with_speed(np.unique(tr.vehicle_id, return_inverse=True)[1], tr.t, tr.v, inside))
    assert sum(b["samples"] for b in bands) == 146115  # the acceleration samples of the realism statistics
    std = [b["acc_std_m_s2"] for b in bands]
    assert std == pytest.approx([0.688, 0.592, 0.467, 0.454], abs=1e-3)
    assert [round(100 * b["decel_gt2_share"], 2) for b in bands] == [0.84, 0.61, 0.20, 0.17]


def test_spacings_by_speed_band_on_known_samples():
    """Lane 1 at one time: cars at 0, 10 and 30 m moving at 3, 5 and 7 m/s; lane 2: one car at 5 m. Each
    follower's spacing is to the nearest car ahead in its own lane; the front car and the lone car have none."""
    from cosim.sumo.realism import leaders, spacing_bands, time_headways

    t = np.zeros(4)
    x = np.array([0.0, 10.0, 30.0, 5.0])
    v = np.array([3.0, 5.0, 7.0, 3.0])
    lane = np.array([1, 1, 1, 2])
    f, lead = leaders(t, x, lane, np.ones(4, bool))
    assert sorted(zip(f.tolist(), lead.tolist())) == [(0, 1), (1, 2)]
    assert np.sort(time_headways(t, x, v, lane, np.ones(4, bool))) == pytest.approx([10 / 3, 4.0])
    bands = spacing_bands(t, x, v, lane, np.array([True, True, True, False]))
    got = {(b["v_lo_m_s"], b["v_hi_m_s"]): (b["samples"], b["median_m"], b["mean_m"]) for b in bands}
    assert got[(2.0, 4.0)] == (1, 10.0, 10.0) and got[(4.0, 6.0)] == (1, 20.0, 20.0)
    assert got[(6.0, 8.0)][0] == 0 and np.isnan(got[(6.0, 8.0)][1])
    assert spacing_bands(t, x, v, lane, np.array([False, True, False, False]))[0]["samples"] == 0  # followers only


def test_i80_spacings_have_a_long_upper_tail_at_queue_speeds():
    """The shipped I-80 window: at 6-10 m/s the mean spacing exceeds the median by about 10 % and the 85th
    percentile the median by 45-50 % (the long gaps docs/results.md says the SUMO queues lack)."""
    from cosim.sumo.realism import I80_WINDOW, _read_i80, spacing_bands

    _, tr = _read_i80(None)
    bands = {b["v_lo_m_s"]: b for b in spacing_bands(tr.t, tr.x, tr.v, tr.lane, I80_WINDOW.contains(tr.x, tr.t))}
    assert [round(bands[v]["median_m"], 1) for v in (6.0, 8.0)] == [16.0, 17.9]
    assert [round(bands[v]["p85_m"], 1) for v in (6.0, 8.0)] == [23.1, 26.8]
    assert [round(bands[v]["mean_m"], 1) for v in (6.0, 8.0)] == [17.5, 19.7]
