"""bench/realism_draw_moments.py: how much of the default plant's seed-to-seed spread its per-run draw of
drivers explains (docs/results.md, "Do the SUMO drivers behave like real ones?")."""

import json
from pathlib import Path

import numpy as np
import pytest

from bench.realism_draw_moments import draw_means, draw_moments, explained, report_draw
from bench_tools import run_tool as run_bench_tool
from cosim.sumo.scenarios import load_sumo_scenario

RESULTS = Path(__file__).resolve().parents[1] / "bench" / "results"


def run_tool(*args):
    return run_bench_tool("realism_draw_moments", *args)


@pytest.fixture(scope="module")
def draw():
    return load_sumo_scenario("sumo-ngsim-idm-hier").driver_draw


def test_a_runs_draw_is_the_plants_own_and_seeded(draw):
    from cosim.sumo.drivers import run_mix  # lazy: the plant's draw, imported only to compare with
    cfg = load_sumo_scenario("sumo-ngsim-idm-hier")
    mix = run_mix(draw, cfg.demand.mix, 7)
    types = [mix.car, *(v.vtype for v in mix.variants)]
    want = [np.mean(np.log([getattr(t, p) for t in types])) for p in draw.population["parameters"]]
    np.testing.assert_allclose(draw_means(draw, 7), want, atol=1e-3)  # the vTypes hold 4 decimals
    np.testing.assert_array_equal(draw_means(draw, 7), draw_means(draw, 7))
    assert not np.allclose(draw_means(draw, 7), draw_means(draw, 8))


def test_explained_variance_is_one_for_a_line_and_small_for_noise():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    assert explained(x, 1.0 + x @ [0.5, -2.0, 1.0]) == pytest.approx(1.0)
    assert explained(x, rng.normal(size=200)) < 0.05


def test_ratios_made_from_the_draws_are_explained_and_shuffled_ones_are_not(draw):
    seeds = range(60)
    means = np.array([draw_means(draw, s) for s in seeds])
    y = 1.0 + 3.0 * (means[:, 1] - means[:, 1].mean()) - 2.0 * (means[:, 0] - means[:, 0].mean())
    rows = [{"seed": s, "ratios": {"speed_std_kmh": float(v), "period_s": float(w)}}
            for s, v, w in zip(seeds, y, np.random.default_rng(1).permutation(y))]
    rep = draw_moments(draw, rows)
    assert rep["statistics"]["speed_std_kmh"]["r2"] == pytest.approx(1.0)
    assert rep["statistics"]["speed_std_kmh"]["correlation"]["tau"] > 0.5
    assert rep["statistics"]["period_s"]["r2"] < 0.2
    assert set(rep["statistics"]) == {"speed_std_kmh", "period_s"}


def test_the_default_plants_stored_seeds():
    rc, out, err = run_tool("--json")
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["scenario"] == "sumo-ngsim-idm-hier" and rep["seeds"] == 120 and rep["types"] == 100
    for p in rep["parameters"]:  # a draw's mean wanders as a sample mean of 100 does
        assert rep["draw_mean_log_std"][p] == pytest.approx(rep["expected_log_std"][p], rel=0.25)
    stats = rep["statistics"]
    assert stats["acc_std_m_s2"]["r2"] > 0.6 and stats["speed_std_kmh"]["r2"] > 0.5
    assert stats["speed_std_kmh"]["correlation"]["tau"] < 0 and stats["speed_std_kmh"]["correlation"]["accel"] < 0


def test_the_draw_is_the_one_the_reports_record(tmp_path, draw):
    stored = json.loads((RESULTS / "realism-sumo-ngsim-idm-hier-seeds0-19.json").read_text())
    assert report_draw([stored], [RESULTS / "realism-sumo-ngsim-idm-hier-seeds0-19.json"]) == draw
    other = json.loads(json.dumps(stored))
    other["plant"]["driver_draw"]["types"] = 1000
    other["per_seed"] = [dict(r, seed=r["seed"] + 500) for r in other["per_seed"]]
    (tmp_path / "other.json").write_text(json.dumps(other))
    rc, out, err = run_tool(str(RESULTS / "realism-sumo-ngsim-idm-hier-seeds0-19.json"), str(tmp_path / "other.json"))
    assert rc == 2 and "draw their drivers differently" in err and len(err.strip().splitlines()) == 1


def test_bad_input_exits_2_with_one_line():
    rc, out, err = run_tool("no-such-report.json")
    assert rc == 2 and "no-such-report.json: no such file" in err and len(err.strip().splitlines()) == 1
    rc, out, err = run_tool(str(RESULTS / "realism-sumo-ngsim-idm-20seeds.json"))
    assert rc == 2 and "realism-sumo-ngsim-idm-20seeds.json" in err and "not drawn per run" in err and "Traceback" not in err
