"""Fit of the three-parameter FD: recovery within its own intervals, interval coverage,
robustness, identifiability refusal, Greenshields comparison, equilibrium and result file."""

import json

import numpy as np
import pytest

from calibration.calibrate import PAPER_FD, calibrate_arrays, evaluate_fd, load_calibration
from calibration.fit import FitError, fit_greenshields, fit_three_parameter, rho_m_from_lanes
from models.fd import Greenshields, ThreeParameter, fd_from_dict

TRUE = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)  # the paper's NGSIM fit


def _data(rng, n=300, sigma_veh_h=150.0, lo=0.05, hi=0.85, fd=TRUE):
    k = rng.uniform(lo, hi, n) * fd.rho_m
    q = fd.Q(k) + rng.normal(0.0, sigma_veh_h / 3600.0, n)
    return k, q


def test_rho_m_from_lanes():
    assert rho_m_from_lanes(6, 5.0, 1.5) == pytest.approx(0.8)
    with pytest.raises(ValueError):
        rho_m_from_lanes(0)


def test_recovers_known_parameters_within_its_confidence_intervals():
    # One fixed draw; that 95 % intervals hold the truth 95 % of the time is the next test.
    rng = np.random.default_rng(7)
    k, q = _data(rng)
    r = fit_three_parameter(k, q, 0.8)
    truth = {"zeta": TRUE.zeta, "kappa": TRUE.kappa, "p": TRUE.p}
    for name, val in truth.items():
        lo, hi = r.params[name]["ci"]
        assert lo < val < hi, (name, val, r.params[name])
        assert hi - lo < 0.5 * val  # and the intervals are informative
    assert r.r2 > 0.95
    assert r.rmse * 3600 == pytest.approx(150.0, rel=0.15)  # residual scale = noise
    assert r.n == 300 and r.n_congested > 100 and r.n_free > 30
    assert r.fd.rho_c == pytest.approx(TRUE.rho_c, rel=0.03)
    rc = r.derived["rho_c"]
    assert rc["ci"][0] < TRUE.rho_c < rc["ci"][1]


@pytest.mark.parametrize("loss", ["huber", "linear"])
def test_interval_coverage_is_nominal(loss):
    rng = np.random.default_rng(2024)
    hits = {"zeta": 0, "kappa": 0, "p": 0}
    reps = 60
    for _ in range(reps):
        k, q = _data(rng, n=150, sigma_veh_h=250.0)
        r = fit_three_parameter(k, q, 0.8, loss=loss)
        for name, val in (("zeta", TRUE.zeta), ("kappa", TRUE.kappa), ("p", TRUE.p)):
            lo, hi = r.params[name]["ci"]
            hits[name] += lo < val < hi
    for name, h in hits.items():
        assert 0.85 <= h / reps <= 1.0, (name, h / reps)


def test_robust_loss_resists_outlying_cells():
    rng = np.random.default_rng(99)
    k, q = _data(rng, n=300, sigma_veh_h=100.0)
    bad = rng.choice(k.size, 30, replace=False)  # 10 % of the cells grossly wrong
    q[bad] *= rng.uniform(0.1, 0.4, bad.size)
    robust = fit_three_parameter(k, q, 0.8, loss="huber")
    plain = fit_three_parameter(k, q, 0.8, loss="linear")
    rho = np.linspace(0.02, 0.7, 200)
    err_r = np.max(np.abs(robust.fd.Q(rho) - TRUE.Q(rho)))
    err_p = np.max(np.abs(plain.fd.Q(rho) - TRUE.Q(rho)))
    assert err_r < 0.5 * err_p
    assert err_r * 3600 < 250.0


def test_free_flow_only_data_is_refused():
    rng = np.random.default_rng(1)
    k, q = _data(rng, n=200, lo=0.02, hi=0.2)  # all below rho_c = 0.31 rho_m
    with pytest.raises(FitError, match="cannot identify the congested branch.*free flow"):
        fit_three_parameter(k, q, 0.8)


def test_too_few_or_unphysical_points_refused():
    with pytest.raises(FitError, match="only 3 usable"):
        fit_three_parameter([0.1, 0.2, 0.3], [1.0, 1.5, 1.2], 0.8)
    rng = np.random.default_rng(2)
    k, q = _data(rng, n=50)
    with pytest.raises(FitError, match="reach the jam density"):
        fit_three_parameter(k, q, 0.3)
    with pytest.raises(ValueError, match="unknown loss"):
        fit_three_parameter(k, q, 0.8, loss="l7")


def test_greenshields_comparison_fit():
    g = Greenshields(15.0, 0.16)
    rng = np.random.default_rng(4)
    k = rng.uniform(0.01, 0.15, 200)
    q = g.Q(k) + rng.normal(0, 0.01, k.size)
    r = fit_greenshields(k, q)
    assert r.fd.v_f == pytest.approx(15.0, rel=0.02)
    assert r.fd.rho_m == pytest.approx(0.16, rel=0.02)
    fixed = fit_greenshields(k, q, rho_m=0.16)
    assert fixed.params["rho_m_fixed"] and fixed.fd.v_f == pytest.approx(15.0, rel=0.02)


def test_equilibrium_and_result_file_round_trip(tmp_path):
    rng = np.random.default_rng(8)
    k, q = _data(rng)
    res = calibrate_arrays(k, q, rho_m=0.8, rho_star=0.32, tau=60.0, L=500.0,
                           reference_fd=PAPER_FD, data={"source": "synthetic"})
    eq = res.to_dict()["equilibrium"]
    # the paper's equilibrium at 320 veh/km: v* = 22.3 km/h, lambda2 about 3.5 m/s
    assert eq["v_star_km_h"] == pytest.approx(22.3, abs=1.0)
    assert eq["lambda1"] == eq["v_star"]
    assert eq["lambda2"] == pytest.approx(-float(res.fd.dQ(0.32)), rel=1e-9)
    assert eq["t_F"] == pytest.approx(500 / eq["lambda1"] + 500 / eq["lambda2"])
    lo, hi = eq["ci"]["lambda2"]["ci"]
    lam2_true = -float(TRUE.dQ(0.32))
    assert lo < lam2_true < hi
    path = res.save(tmp_path / "cal.json")
    d = json.loads(path.read_text())
    assert d["format_version"] == 1
    assert set(d) >= {"fd", "fit", "data", "equilibrium"}
    fd, rho_star, dd = load_calibration(path)
    assert isinstance(fd, ThreeParameter) and fd == fd_from_dict(d["fd"])
    assert rho_star == pytest.approx(0.32)
    assert dd["fit"]["reference"]["r2"] > 0.9
    # demand instead of density: congested equilibrium carrying q*
    res2 = calibrate_arrays(k, q, rho_m=0.8, q_star=7000 / 3600)
    e2 = res2.to_dict()["equilibrium"]
    assert e2["q_star_veh_h"] == pytest.approx(7000, rel=1e-6)
    assert e2["rho_star"] > res2.fd.rho_c
    with pytest.raises(ValueError, match="free flow"):
        calibrate_arrays(k, q, rho_m=0.8, rho_star=0.1)


def test_load_calibration_refuses_bad_files(tmp_path):
    p = tmp_path / "x.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not a JSON calibration result"):
        load_calibration(p)
    p.write_text(json.dumps({"format_version": 2, "fd": TRUE.to_dict()}))
    with pytest.raises(ValueError, match="format_version 2 is not supported"):
        load_calibration(p)


def test_evaluate_fd_on_exact_data():
    k = np.linspace(0.01, 0.7, 50)
    out = evaluate_fd(TRUE, k, TRUE.Q(k), rho_star=0.32)
    assert out["rmse"] == pytest.approx(0.0, abs=1e-12) and out["r2"] == pytest.approx(1.0)
    assert out["equilibrium"]["v_star_km_h"] == pytest.approx(22.3, abs=0.5)


def test_block_bootstrap_intervals():
    from calibration.fit import bootstrap_three_parameter

    rng = np.random.default_rng(21)
    k, q = _data(rng, n=200, sigma_veh_h=200.0)
    fit = fit_three_parameter(k, q, 0.8)
    with pytest.raises(ValueError, match="explicit numpy Generator"):
        bootstrap_three_parameter(k, q, fit, n_boot=5)
    b = bootstrap_three_parameter(k, q, fit, groups=np.arange(k.size) // 4, n_boot=100,
                                  rng=np.random.default_rng(0),
                                  derived={"lambda2": lambda f: -float(f.dQ(0.32))})
    assert b["n_boot"] == 100 and b["n_failed"] == 0 and b["n_groups"] == 50
    for name, val in (("zeta", TRUE.zeta), ("kappa", TRUE.kappa), ("p", TRUE.p)):
        lo, hi = b["params"][name]["ci"]
        assert lo < val < hi, name
        # independent points: bootstrap and asymptotic standard errors agree roughly
        assert 0.6 < b["params"][name]["se"] / fit.params[name]["se"] < 1.6, name
    lo, hi = b["derived"]["lambda2"]["ci"]
    assert lo < -float(TRUE.dQ(0.32)) < hi
    again = bootstrap_three_parameter(k, q, fit, groups=np.arange(k.size) // 4, n_boot=100,
                                      rng=np.random.default_rng(0))
    assert again["params"] == b["params"]  # same seed, same result


def _synthetic(fd, n=400, seed=7, noise=0.02):
    rng = np.random.default_rng(seed)
    k = rng.uniform(0.02, 0.95, n) * fd.rho_m
    return k, fd.Q(k) * (1 + rng.normal(0, noise, n))


def test_result_notes_flag_implausible_values_dropped_resamples_and_rho_star_near_rho_c():
    from calibration.calibrate import calibrate_arrays

    fd = ThreeParameter.from_units(900.0, 25.0, 0.15, 461.5)  # 81 km/h, 1731 veh/h/lane, 3 lanes
    k, q = _synthetic(fd)
    ok = calibrate_arrays(k, q, rho_m=fd.rho_m, data={"n_lanes": 3}, greenshields=False)
    assert not [n for n in ok.data["notes"] if "implausible" in n], ok.data["notes"]
    # the same cells read as if they were one lane: capacity and jam density per lane far too high
    one = calibrate_arrays(k, q, rho_m=fd.rho_m, data={"n_lanes": 1}, greenshields=False)
    notes = " ".join(one.data["notes"])
    assert "implausible capacity" in notes and "implausible jam density 462 veh/km/lane" in notes
    # the paper's own NGSIM diagram has a free-flow speed of 39 km/h (fitted on congested data): flagged
    paper = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
    kp, qp = _synthetic(paper)
    fp = calibrate_arrays(kp, qp, rho_m=paper.rho_m, data={"n_lanes": 6}, greenshields=False)
    assert any("implausible free-flow speed 39 km/h" in n for n in fp.data["notes"])
    # bootstrap without time blocks
    b = calibrate_arrays(k, q, rho_m=fd.rho_m, data={"n_lanes": 3}, greenshields=False, bootstrap=20, seed=1)
    assert any("cells resampled one by one" in n for n in b.data["notes"])
    # rho* at the critical density: inside the interval of rho_c
    near = calibrate_arrays(k, q, rho_m=fd.rho_m, data={"n_lanes": 3}, greenshields=False,
                            rho_star=ok.fit.fd.rho_c * 1.001)
    assert any("lies inside the interval of rho_c" in n for n in near.data["notes"])
    far = calibrate_arrays(k, q, rho_m=fd.rho_m, data={"n_lanes": 3}, greenshields=False, rho_star=0.3)
    assert not any("interval of rho_c" in n for n in far.data["notes"])


def test_result_notes_count_dropped_bootstrap_resamples():
    from calibration.calibrate import result_notes

    class Fit:
        fd = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
        derived = {}

    notes = result_notes(Fit(), None, {"n_boot": 200, "n_failed": 93}, False, {"n_lanes": 6})
    assert any("93 of 200 resamples were dropped" in n and "conditional on the 107" in n for n in notes)
