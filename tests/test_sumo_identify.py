"""The identification of the design model (cosim.sumo.identify) on synthetic data of the linearized
ARZ plant with known lambda2 and tau: the fits must recover them. No SUMO."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.sumo.identify import (IdentifyParams, design_model, fit_linear_model, front_speed,
                                 greenshields_through, linear_response)

Q0, L1, L, NX = 0.75, 3.3, 1000.0, 40


def _params(**kw):
    return IdentifyParams(lambda2_grid=(1.5, 6.0, 10), tau_grid=(10.0, 600.0, 10), **kw)


def test_greenshields_through_reproduces_the_slopes():
    m = design_model(Q0, L1, 2.7, 45.0, L)
    assert m.lambda1 == pytest.approx(L1)
    assert m.lambda2 == pytest.approx(2.7)
    assert m.eq.q_star == pytest.approx(Q0)
    fd = greenshields_through(0.2, 3.0, 4.0)
    assert fd.rho_c < 0.2 < fd.rho_m


@pytest.mark.parametrize("lambda2, tau", [(3.2, 60.0), (4.5, 150.0), (2.2, 30.0)])
def test_fit_recovers_lambda2_and_tau_from_the_linear_model(lambda2, tau):
    p = _params()
    times, values = p.schedule(Q0)
    truth = linear_response(design_model(Q0, L1, lambda2, tau, L), NX, times, values, p.T, p.dt_cell)
    rng = np.random.default_rng(0)
    noisy = truth + rng.normal(0.0, 0.004, truth.shape)  # about 10 % of the response's RMS
    fit = fit_linear_model(noisy, Q0, L1, L, p)
    assert fit["lambda2"] == pytest.approx(lambda2, rel=0.03)
    assert fit["tau"] == pytest.approx(tau, rel=0.15)
    assert fit["rms_residual"] == pytest.approx(0.004 / np.sqrt(24), rel=0.15)  # the noise in 6 x 4 blocks
    # a wrong model leaves a systematic residual
    other = linear_response(design_model(Q0, L1, 1.3 * lambda2, tau, L), NX, times, values, p.T, p.dt_cell)
    assert np.sqrt(np.mean((other - truth)[30:] ** 2)) > 0.004


@pytest.mark.parametrize("lambda2", [2.5, 3.2, 5.0])
def test_front_speed_from_the_arrival_of_the_flow_change(lambda2):
    p = _params()
    times, values = p.schedule(Q0)
    dq = linear_response(design_model(Q0, L1, lambda2, 60.0, L), NX, times, values, p.T, p.dt_cell, quantity="q")
    dq = dq + np.random.default_rng(1).normal(0.0, 0.01, dq.shape)
    t_edges = np.arange(dq.shape[0] + 1) * p.dt_cell
    x = (np.arange(NX) + 0.5) * L / NX
    fr = front_speed(t_edges, x, dq, p, L)
    assert fr["lambda2"] == pytest.approx(lambda2, rel=0.06)
    assert fr["intercept_s"] == pytest.approx(0.0, abs=15.0)  # the change leaves x = L at the step


def test_bad_identify_parameters_are_refused():
    with pytest.raises(ValueError, match="t_up"):
        IdentifyParams(t_up=700.0)
    with pytest.raises(ValueError, match="dq"):
        IdentifyParams(dq=0.0)
    with pytest.raises(ValueError, match="whole number"):
        IdentifyParams(t_up=305.0)
    with pytest.raises(ValueError, match="seeds"):
        IdentifyParams(seeds=())


@pytest.mark.parametrize("argv, what", [(["--dq", "0"], "--dq"), (["--dq", "0.5"], "--dq"), (["--seeds", "3-1"], "--seeds")])
def test_identify_cli_refuses_bad_input_with_one_line(capsys, argv, what):
    from cosim.cli import main

    assert main(["sumo-identify", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and what in err[0]


def test_design_scenario_names_the_shipped_models():
    from cosim.sumo.identify import IDENTIFIED_CALIBRATION
    from cosim.study.sumo_compare import design_scenario

    fd = design_scenario("fd")
    assert fd.model.lambda2 == pytest.approx(design_scenario(None).model.lambda2)
    if IDENTIFIED_CALIBRATION.is_file():
        ident = design_scenario("identified", "sumo-strong-waves")
        d = __import__("json").loads(IDENTIFIED_CALIBRATION.read_text())["design_values"]
        assert ident.model.lambda1 == pytest.approx(d["lambda1"])
        assert ident.model.lambda2 == pytest.approx(d["lambda2"])
        assert ident.tau == pytest.approx(d["tau"])
        with pytest.raises(ValueError, match="identified on sumo-strong-waves, not on scenario sumo-ngsim"):
            design_scenario("identified", "sumo-ngsim")


def test_identified_file_loads_as_a_design_model(tmp_path):
    from cosim.scenarios import scenario_from_calibration
    from cosim.sumo.identify import write_identified_calibration

    res = {"q_star": Q0, "lambda1": L1, "lambda2": 3.0, "lambda2_front": 3.4, "tau": 80.0, "L": L,
           "fit_at_bound": {"lambda2": False, "tau": False}, "what": "test", "config": {}}
    sc = scenario_from_calibration(write_identified_calibration(res, tmp_path / "a.json"))
    assert (sc.model.lambda1, sc.model.lambda2, sc.tau) == pytest.approx((L1, 3.0, 80.0))
    assert sc.model.eq.q_star == pytest.approx(Q0)
    # a fit on the bound of its search is not an identification: front speed and the fallback tau
    res["fit_at_bound"] = {"lambda2": True, "tau": True}
    sc = scenario_from_calibration(write_identified_calibration(res, tmp_path / "b.json", fallback_tau=60.0))
    assert (sc.model.lambda2, sc.tau) == pytest.approx((3.4, 60.0))
