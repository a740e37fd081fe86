"""Edie's generalized definitions: exact answers on synthetic trajectories, conservation, API."""

import time

import numpy as np
import pytest

from calibration.edie import EdieFields, edie_fields, uniform_edges


def _platoon(n_veh, spacing, v, t_end, dt_s=0.1, x_front=1000.0, lane=None):
    """Vehicles i = 0..n-1 at x = x_front - i*spacing + v t, sampled every dt_s on [0, t_end]."""
    t = np.arange(0.0, t_end + 1e-9, dt_s)
    ids = np.repeat(np.arange(n_veh), t.size)
    tt = np.tile(t, n_veh)
    xx = x_front - ids * spacing + v * tt
    ln = None if lane is None else np.full(ids.size, lane)
    return ids, tt, xx, ln


def _reference(vehicle_id, t, x, xe, te):
    """Slow, obviously correct Edie: loop over segments and pieces (the test oracle)."""
    n_t, n_x = te.size - 1, xe.size - 1
    tts, ttd = np.zeros((n_t, n_x)), np.zeros((n_t, n_x))
    for vid in np.unique(vehicle_id):
        m = vehicle_id == vid
        o = np.argsort(t[m])
        tv, xv = t[m][o], x[m][o]
        for k in range(tv.size - 1):
            ta, tb, xa, xb = tv[k], tv[k + 1], xv[k], xv[k + 1]
            ss = [0.0, 1.0]
            ss += [(e - ta) / (tb - ta) for e in te if ta < e < tb]
            if xb != xa:
                ss += [(e - xa) / (xb - xa) for e in xe if min(xa, xb) < e < max(xa, xb)]
            ss = sorted(ss)
            for s0, s1 in zip(ss[:-1], ss[1:]):
                if s1 <= s0:
                    continue
                sm = 0.5 * (s0 + s1)
                tm, xm = ta + sm * (tb - ta), xa + sm * (xb - xa)
                i = np.searchsorted(te, tm, side="right") - 1
                j = np.searchsorted(xe, xm, side="right") - 1
                if 0 <= i < n_t and 0 <= j < n_x:
                    tts[i, j] += (s1 - s0) * (tb - ta)
                    ttd[i, j] += (s1 - s0) * (xb - xa)
    return tts, ttd


def test_uniform_platoon_exact_density_flow_speed():
    # spacing 10 m, speed 10 m/s: k = 0.1 veh/m, q = 1 veh/s, v = 10 m/s in every cell.
    ids, t, x, _ = _platoon(n_veh=400, spacing=10.0, v=10.0, t_end=200.0, x_front=3000.0)
    f = edie_fields(ids, t, x, uniform_edges(1000, 1500, 20), uniform_edges(30, 180, 15))
    assert isinstance(f, EdieFields)
    assert f.tts.shape == (10, 25) == f.ttd.shape
    np.testing.assert_allclose(f.density, 0.1, rtol=1e-9)
    np.testing.assert_allclose(f.flow, 1.0, rtol=1e-9)
    np.testing.assert_allclose(f.speed, 10.0, rtol=1e-12)
    np.testing.assert_allclose(f.tts, 20.0 * 15.0 * 0.1, rtol=1e-9)


def test_vehicle_standing_still():
    t = np.arange(0.0, 60.0 + 1e-9, 0.1)
    f = edie_fields(np.full(t.size, 7), t, np.full(t.size, 25.0), uniform_edges(0, 100, 20),
                    uniform_edges(0, 60, 15))
    expect = np.zeros((4, 5))
    expect[:, 1] = 15.0  # 15 s per time cell in the cell [20, 40) m
    np.testing.assert_allclose(f.tts, expect, atol=1e-9)
    np.testing.assert_array_equal(f.ttd, 0.0)
    assert np.all(f.speed[:, 1] == 0.0)
    assert np.all(np.isnan(f.speed[:, [0, 2, 3, 4]]))  # no vehicle there: speed undefined


def test_vehicle_crossing_several_cells_in_one_sample():
    # One segment (0 s, 0 m) -> (10 s, 100 m): 5 x cells of 20 m, 2 t cells of 5 s.
    f = edie_fields([1, 1], [0.0, 10.0], [0.0, 100.0], uniform_edges(0, 100, 20),
                    uniform_edges(0, 10, 5))
    np.testing.assert_allclose(f.tts, [[2, 2, 1, 0, 0], [0, 0, 1, 2, 2]], atol=1e-12)
    np.testing.assert_allclose(f.ttd, [[20, 20, 10, 0, 0], [0, 0, 10, 20, 20]], atol=1e-12)
    assert f.tts.sum() == pytest.approx(10.0) and f.ttd.sum() == pytest.approx(100.0)


def test_segment_through_a_cell_corner_and_on_edges():
    # (0, 0) -> (10, 40): passes exactly through the corner (5 s, 20 m).
    f = edie_fields([1, 1], [0.0, 10.0], [0.0, 40.0], uniform_edges(0, 40, 20),
                    uniform_edges(0, 10, 5))
    np.testing.assert_allclose(f.tts, [[5, 0], [0, 5]], atol=1e-12)
    np.testing.assert_allclose(f.ttd, [[20, 0], [0, 20]], atol=1e-12)


def test_clipping_and_backward_motion():
    # (-5 s, 110 m) -> (15 s, -10 m): -6 m/s; inside the window from (0, 80) to (10, 20).
    f = edie_fields([1, 1], [-5.0, 15.0], [110.0, -10.0], uniform_edges(0, 100, 20),
                    uniform_edges(0, 10, 5))
    assert f.tts.sum() == pytest.approx(10.0)
    assert f.ttd.sum() == pytest.approx(-60.0)
    np.testing.assert_allclose(f.ttd, [[0, 0, -10, -20, 0], [0, -20, -10, 0, 0]], atol=1e-12)


def _random_trajectories(rng, n_veh=40, n_samp=30):
    ids, ts, xs = [], [], []
    for i in range(n_veh):
        t = np.sort(rng.uniform(-20, 140, n_samp))
        t = t[np.r_[True, np.diff(t) > 1e-6]]
        # mostly forward with stops and occasional backward noise; big jumps between samples
        dxs = rng.normal(8, 10, t.size) * np.diff(np.r_[t[0] - 1, t])
        x = rng.uniform(-50, 150) + np.cumsum(dxs)
        ids.append(np.full(t.size, i))
        ts.append(t)
        xs.append(x)
    return np.concatenate(ids), np.concatenate(ts), np.concatenate(xs)


def test_matches_slow_reference_on_random_trajectories():
    rng = np.random.default_rng(20240401)
    ids, t, x = _random_trajectories(rng)
    xe, te = uniform_edges(0, 300, 20), uniform_edges(0, 120, 15)
    f = edie_fields(ids, t, x, xe, te)
    tts, ttd = _reference(ids, t, x, xe, te)
    np.testing.assert_allclose(f.tts, tts, atol=1e-9)
    np.testing.assert_allclose(f.ttd, ttd, atol=1e-9)


def test_totals_conserved_under_grid_refinement():
    rng = np.random.default_rng(7)
    ids, t, x = _random_trajectories(rng)
    # A window holding every sample: totals equal the sums over all segments exactly.
    xe, te = uniform_edges(-2000, 4000, 60), uniform_edges(-30, 150, 30)
    coarse = edie_fields(ids, t, x, xe, te)
    o = np.lexsort((t, ids))
    same = ids[o][1:] == ids[o][:-1]
    assert coarse.tts.sum() == pytest.approx(np.diff(t[o])[same].sum(), rel=1e-12)
    assert coarse.ttd.sum() == pytest.approx(np.diff(x[o])[same].sum(), rel=1e-12)
    for fx, ft in ((2, 3), (3, 2), (10, 6)):
        fine = edie_fields(ids, t, x, uniform_edges(-2000, 4000, 60 / fx),
                           uniform_edges(-30, 150, 30 / ft))
        agg_tts = fine.tts.reshape(coarse.shape[0], ft, coarse.shape[1], fx).sum(axis=(1, 3))
        agg_ttd = fine.ttd.reshape(coarse.shape[0], ft, coarse.shape[1], fx).sum(axis=(1, 3))
        np.testing.assert_allclose(agg_tts, coarse.tts, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(agg_ttd, coarse.ttd, rtol=1e-10, atol=1e-8)


def test_sample_order_and_id_type_do_not_matter():
    rng = np.random.default_rng(3)
    ids, t, x = _random_trajectories(rng, n_veh=15)
    xe, te = uniform_edges(0, 200, 25), uniform_edges(0, 120, 10)
    a = edie_fields(ids, t, x, xe, te)
    p = rng.permutation(ids.size)
    b = edie_fields(np.array([f"veh.{i}" for i in ids[p]]), t[p], x[p], xe, te)
    np.testing.assert_allclose(a.tts, b.tts, atol=1e-12)
    np.testing.assert_allclose(a.ttd, b.ttd, atol=1e-12)


def test_per_lane_fields_and_pooled_total():
    i1, t1, x1, l1 = _platoon(200, 10.0, 10.0, 60.0, x_front=1500.0, lane=1)
    i2, t2, x2, l2 = _platoon(200, 20.0, 15.0, 60.0, x_front=2500.0, lane=3)
    ids = np.r_[i1, i2 + 1000]
    f = edie_fields(ids, np.r_[t1, t2], np.r_[x1, x2], uniform_edges(1000, 1400, 20),
                    uniform_edges(0, 60, 15), lane=np.r_[l1, l2])
    assert list(f.lanes) == [1, 3]
    assert f.tts_lane.shape == (2, 4, 20)
    np.testing.assert_allclose(f.density_lane[0], 0.1, rtol=1e-9)
    np.testing.assert_allclose(f.density_lane[1], 0.05, rtol=1e-9)
    np.testing.assert_allclose(f.speed_lane[1], 15.0, rtol=1e-12)
    np.testing.assert_allclose(f.density, 0.15, rtol=1e-9)  # pooled = total over lanes
    np.testing.assert_allclose(f.flow, 0.1 * 10 + 0.05 * 15, rtol=1e-9)
    np.testing.assert_allclose(f.tts, f.tts_lane.sum(axis=0))


def test_lane_change_segment_counts_in_the_lane_of_its_first_sample():
    f = edie_fields([1, 1, 1], [0.0, 5.0, 10.0], [0.0, 50.0, 100.0], uniform_edges(0, 100, 50),
                    uniform_edges(0, 10, 10), lane=[2, 4, 4])
    np.testing.assert_allclose(f.tts_lane[:, 0, :], [[5, 0], [0, 5]])


def test_max_gap_skips_lost_vehicles():
    f = edie_fields([1, 1, 1], [0.0, 1.0, 30.0], [0.0, 10.0, 40.0], uniform_edges(0, 50, 50),
                    uniform_edges(0, 30, 30), max_gap=5.0)
    assert f.tts.sum() == pytest.approx(1.0)
    assert f.n_gap_segments == 1


def test_nonuniform_edges_and_empty_input():
    f = edie_fields([1, 1], [0.0, 10.0], [0.0, 100.0], [0, 10, 100], [0, 2, 10])
    np.testing.assert_allclose(f.tts, [[1, 1], [0, 8]], atol=1e-12)
    np.testing.assert_allclose(f.density, f.tts / np.outer([2, 8], [10, 90]))
    e = edie_fields([], [], [], [0, 10], [0, 10])
    assert e.tts.shape == (1, 1) and e.tts.sum() == 0 and np.isnan(e.speed).all()


def test_bad_inputs_refused():
    xe, te = uniform_edges(0, 100, 20), uniform_edges(0, 10, 5)
    with pytest.raises(ValueError, match="duplicate samples"):
        edie_fields([1, 1, 1], [0.0, 1.0, 1.0], [0.0, 1.0, 2.0], xe, te)
    with pytest.raises(ValueError, match="same length"):
        edie_fields([1, 1], [0.0, 1.0, 2.0], [0.0, 1.0], xe, te)
    with pytest.raises(ValueError, match="finite"):
        edie_fields([1, 1], [0.0, np.nan], [0.0, 1.0], xe, te)
    with pytest.raises(ValueError, match="strictly increasing"):
        edie_fields([1, 1], [0.0, 1.0], [0.0, 1.0], [0, 20, 20], te)
    with pytest.raises(ValueError, match="whole number of cells"):
        uniform_edges(0, 84, 20)
    with pytest.raises(ValueError, match="empty window"):
        uniform_edges(10, 10, 20)


def test_fast_on_a_full_camera_sized_input():
    rng = np.random.default_rng(11)
    n_veh, n_samp = 2000, 100  # 200k samples at 0.1 s, like the shipped I-80 file
    t = np.tile(np.arange(n_samp) * 0.1, n_veh) + np.repeat(rng.uniform(0, 1000, n_veh), n_samp)
    x = np.repeat(rng.uniform(0, 20, n_veh), n_samp) + 8.0 * (t - np.repeat(t[::n_samp], n_samp))
    ids = np.repeat(np.arange(n_veh), n_samp)
    edie_fields(ids[:10], t[:10], x[:10], uniform_edges(0, 80, 20), uniform_edges(0, 1005, 15))
    t0 = time.perf_counter()
    f = edie_fields(ids, t, x, uniform_edges(0, 80, 20), uniform_edges(0, 1005, 15),
                    lane=ids % 6)
    assert time.perf_counter() - t0 < 2.0
    assert f.tts_lane.shape == (6, 67, 4)
