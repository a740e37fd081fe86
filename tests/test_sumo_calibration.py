"""The SUMO segment's design model: the shipped calibration and a short end-to-end calibration run
(SUMO open loop with trajectories -> NGSIM-style export -> calibration tool)."""

from __future__ import annotations

import json
import math

import pytest

from calibration.calibrate import load_calibration
from cosim.sumo.calibrate_segment import DEFAULT_CALIBRATION, calibrate_segment, w99_jam_density
from cosim.sumo.plant import SumoPlantConfig
from models.fd import DesignModel, Equilibrium
from sumo_net.demand import DemandParams, DemandProfile


def test_w99_jam_density_of_the_default_cars():
    cfg = SumoPlantConfig()
    assert w99_jam_density(cfg) == pytest.approx(3 / 6.5)  # 3 lanes / (5 m + cc0 1.5 m)


def test_shipped_calibration_is_a_congested_design_model_for_the_default_plant():
    fd, rho_star, d = load_calibration(DEFAULT_CALIBRATION)
    eq = d["equilibrium"]
    cfg = SumoPlantConfig()
    assert DEFAULT_CALIBRATION.stat().st_size < 100_000  # small: no per-cell arrays
    assert fd.rho_m == pytest.approx(w99_jam_density(cfg))
    assert eq["q_star"] == pytest.approx(cfg.q_warmup) and eq["tau"] == 60.0
    assert eq["L"] == cfg.network.segment_length
    assert rho_star > fd.rho_c  # congested branch
    design = DesignModel(Equilibrium(fd, rho_star), tau=eq["tau"], L=eq["L"])
    assert design.lambda1 == pytest.approx(eq["lambda1"]) and design.lambda2 == pytest.approx(eq["lambda2"])
    assert design.t_F == pytest.approx(eq["t_F"])
    # the numbers docs/sumo.md reports (seed 0): lambda1 = v* ~ 3.3 m/s, lambda2 ~ 3.2 m/s
    assert 3.0 < eq["lambda1"] < 3.6 and 2.9 < eq["lambda2"] < 3.5
    assert 0.20 < rho_star < 0.25
    # the free branch is observed (warm-up included): v_f near the desired speeds, capacity on 3 lanes
    assert 80 < d["fd_units"]["v_f_km_h"] < 100 and 4000 < d["fd_units"]["q_max_veh_h"] < 5200
    assert d["fit"]["r2"] > 0.75 and d["fit"]["n_free"] > 100
    # made from the current default plant: regenerate it when the defaults change
    now = json.loads(json.dumps(cfg.to_dict()))
    for k in ("network", "demand", "meter", "step_length", "warmup", "warmup_q_out", "time_to_teleport"):
        assert d["sumo"]["config"][k] == now[k], (
            f"the default plant's {k} changed since {DEFAULT_CALIBRATION.name} was made: run "
            "cosim.sumo.calibrate_segment.regenerate_default() (cosim sumo-calibrate --install) and update docs/sumo.md")
    assert d["sumo"]["include_warmup"] is True and d["sumo"]["run"]["teleports"] == 0


def test_calibrate_segment_end_to_end(tmp_path):
    pytest.importorskip("libsumo")
    demand = DemandParams(mainline=DemandProfile.step(1.0, 0.77, 300.0), ramp=DemandProfile.constant(0.22))
    cfg = SumoPlantConfig(demand=demand, warmup=300.0)
    out = tmp_path / "cal.json"
    export = tmp_path / "sumo_ngsim.csv.gz"
    res = calibrate_segment(cfg, seed=1, T=300.0, out=out, export_path=export)
    assert export.is_file() and out.is_file()
    fd, rho_star, d = load_calibration(out)
    assert d["data"]["window"] == {"x0": 0.0, "x1": 1000.0, "t0": 0.0, "t1": 600.0}
    assert d["data"]["n_cells"] == 40 * 20 and "cells" not in d["data"]
    assert fd.rho_m == pytest.approx(3 / 6.5)
    eq = d["equilibrium"]
    assert eq["q_star"] == pytest.approx(0.75) and eq["L"] == 1000.0 and eq["tau"] == 60.0
    assert rho_star > fd.rho_c
    assert 2.0 < eq["lambda1"] < 5.0 and 2.0 < eq["lambda2"] < 5.0 and math.isfinite(eq["t_F"])
    assert d["sumo"]["run"]["n_samples"] > 50_000 and d["sumo"]["recorded"] == [0.0, 600.0]
    assert res.summary()["lambda2"] == pytest.approx(eq["lambda2"])


@pytest.mark.parametrize("name", ["sumo-ngsim", "sumo-strong-waves", "sumo-ngsim-idm", "sumo-ngsim-idm-mixed",
                                  "sumo-ngsim-idm-hov", "sumo-ngsim-idm-hier"])
def test_each_scenario_ships_a_calibration_of_its_own_plant(name):
    from cosim.sumo.scenarios import load_sumo_scenario, scenario_calibration

    path = scenario_calibration(name)
    fd, rho_star, d = load_calibration(path)
    cfg = load_sumo_scenario(name)
    now = json.loads(json.dumps(cfg.to_dict()))
    for k in ("network", "demand", "meter", "step_length", "warmup", "warmup_q_out", "time_to_teleport"):
        assert d["sumo"]["config"][k] == now[k], (
            f"scenario {name}: {k} changed since {path.name} was made: run cosim sumo-calibrate --scenario {name} --install")
    assert fd.rho_m == pytest.approx(w99_jam_density(cfg))
    assert rho_star > fd.rho_c  # a congested design equilibrium
    assert d["equilibrium"]["q_star"] == pytest.approx(cfg.q_warmup)
