"""The inlet actuator on SUMO: the variable-speed-limit zone before x = 0 (network, gantry, mapping,
hold time, inlet controllers on a scenario with the zone, refusal without one)."""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import math
import multiprocessing
from dataclasses import replace

import pytest

from cosim.loop import Result
from cosim.sumo.vsl import KMH, VSLParams, speed_limit
from sumo_net.network import (EDGE_SEG, EDGE_UP, EDGE_VSL, MAINLINE_ROUTE, MIN_INSERTION, NetworkParams,
                              build_network, find_binary, write_plain_xml)

# sha256 of the plain XML the default NetworkParams wrote before the VSL option existed (measured on
# the commit before it): the default must keep writing exactly these files
DEFAULT_PLAIN_XML = {
    "onramp.con.xml": "898b0b0638838208d88ac6778b780b49ae5606befe671143997f895914e235f8",
    "onramp.edg.xml": "9317fedc28adefdd6e20e02198d47b9076c6b5f4b0df05ea40c227b162eff64c",
    "onramp.nod.xml": "506c68e1c36a5c90b362f4f302b5747a1e5f32830be28e5fd4b02148c87e015f",
    "onramp.tll.xml": "09d37351131f30fa3d9ea43718da190906a9d9f71d86d4a4f1666f13f6bf794f",
    "onramp.typ.xml": "401e902e94f1057f3bb0a69434108a739254fb9dcb3eb4d65c4e696d5a6689de",
}


from sumo_marks import needs_sumo  # noqa: E402  (shared skip mark)


# ------------------------------------------------------------------------------------------ network
def test_default_network_writes_the_files_of_before_the_vsl_option(tmp_path):
    files = write_plain_xml(NetworkParams(), tmp_path)
    got = {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
           for p in (files.nodes, files.edges, files.connections, files.types, files.tllogic)}
    assert got == DEFAULT_PLAIN_XML
    p = NetworkParams()
    assert not p.has_vsl and p.mainline_route() == MAINLINE_ROUTE and EDGE_VSL not in p.edge_offsets()
    assert "vsl_length" not in p.to_dict()  # the plant digest of finished cases is unchanged


def test_plant_config_without_a_zone_has_the_digest_of_before():
    from cosim.sumo.plant import SumoPlantConfig
    from cosim.sumo.scenarios import load_sumo_scenario, read_scenario

    assert "vsl" not in SumoPlantConfig().to_dict()
    d = load_sumo_scenario("sumo-strong-waves").to_dict()
    assert json.loads(json.dumps(d)) == read_scenario("sumo-strong-waves")["config"]  # the file of before


@needs_sumo
def test_network_with_a_zone_splits_the_buffer(tmp_path):
    sumolib = pytest.importorskip("sumolib")
    p = NetworkParams(vsl_length=250.0)
    net = sumolib.net.readNet(str(build_network(p, tmp_path).net))
    up, zone, seg = net.getEdge(EDGE_UP), net.getEdge(EDGE_VSL), net.getEdge(EDGE_SEG)
    assert up.getLength() == pytest.approx(250.0) and zone.getLength() == pytest.approx(250.0)
    assert zone.getLaneNumber() == p.lanes and all(ln.getSpeed() == pytest.approx(p.speed_mainline)
                                                   for ln in zone.getLanes())
    assert zone in up.getOutgoing() and seg in zone.getOutgoing() and seg not in up.getOutgoing()
    assert sorted((c.getFromLane().getIndex(), c.getToLane().getIndex()) for c in zone.getOutgoing()[seg]) == \
        [(i, i) for i in range(p.lanes)]
    assert p.mainline_route() == (EDGE_UP, EDGE_VSL, *MAINLINE_ROUTE[1:])
    assert p.edge_offsets()[EDGE_VSL] == -250.0 and p.edge_offsets()[EDGE_UP] == -500.0
    assert NetworkParams(**p.to_dict()) == p


@pytest.mark.parametrize("bad", [-1.0, math.nan, 500.0 - MIN_INSERTION + 1.0, math.inf])
def test_zone_length_is_checked(bad):
    with pytest.raises(ValueError, match="vsl_length"):
        NetworkParams(vsl_length=bad)


# ------------------------------------------------------------------------------------------ mapping
def test_mapping_is_commanded_flow_over_zone_density_clipped_and_on_the_signs_steps():
    p = VSLParams()
    rho = 0.06  # veh/m, all lanes
    assert speed_limit(60.0 * KMH * rho, rho, p) == pytest.approx(60.0 * KMH)  # exact: q = rho v
    assert speed_limit(64.0 * KMH * rho, rho, p) == pytest.approx(60.0 * KMH)  # nearest 10 km/h
    assert speed_limit(66.0 * KMH * rho, rho, p) == pytest.approx(70.0 * KMH)
    assert speed_limit(10.0 * KMH * rho, rho, p) == pytest.approx(30.0 * KMH)  # floor
    assert speed_limit(-1.0, rho, p) == pytest.approx(30.0 * KMH)
    assert speed_limit(200.0 * KMH * rho, rho, p) == pytest.approx(100.0 * KMH)  # ceiling
    assert speed_limit(0.5, 0.0, p) == p.v_max and speed_limit(0.5, math.nan, p) == p.v_max  # empty zone
    cont = replace(p, quantum=0.0)
    assert speed_limit(64.0 * KMH * rho, rho, cont) == pytest.approx(64.0 * KMH)
    odd = VSLParams(v_min=35.0 * KMH, v_max=95.0 * KMH)  # steps stay inside [v_min, v_max]
    assert speed_limit(1.0, 1.0, odd) == pytest.approx(40.0 * KMH)
    assert speed_limit(10.0, 0.01, odd) == pytest.approx(90.0 * KMH)
    with pytest.raises(ValueError, match="finite"):
        speed_limit(math.nan, rho, p)


@pytest.mark.parametrize("kw,msg", [({"v_min": 0.0}, "v_min"), ({"v_min": 30.0, "v_max": 20.0}, "v_min < v_max"),
                                    ({"hold": -1.0}, "hold"), ({"quantum": math.nan}, "quantum"),
                                    ({"quantum": 100.0}, "wider")])
def test_gantry_parameters_are_checked(kw, msg):
    with pytest.raises(ValueError, match=msg):
        VSLParams(**kw)


# ------------------------------------------------------------------------------------------ SUMO
def _gantry_run() -> dict:
    """In a child process: a short plant with a zone; commands and the limits SUMO holds afterwards."""
    from cosim.sumo.plant import SumoPlant, SumoPlantConfig
    from sumo_net.demand import DemandParams, DemandProfile

    cfg = SumoPlantConfig(network=NetworkParams(vsl_length=250.0), warmup=120.0,
                          demand=DemandParams(mainline=DemandProfile.constant(0.7), ramp=DemandProfile.constant(0.2)),
                          vsl=VSLParams(hold=60.0))
    plant = SumoPlant(cfg)
    plant.reset(3)
    out = {"initial": plant.zone_speed_limits(), "rho0": plant._rho_zone}
    plant._step_period(0.75, 30.0, q_in=0.0)  # lowest inflow: the floor, set at t = 0
    out["after_low"] = plant.zone_speed_limits()
    plant._step_period(0.75, 30.0, q_in=10.0)  # 30 s later: held (hold 60 s)
    out["held"] = plant.zone_speed_limits()
    plant._step_period(0.75, 30.0)  # no inlet command: unchanged
    out["no_cmd"] = plant.zone_speed_limits()
    plant._step_period(0.75, 30.0, q_in=10.0)  # 90 s after the change: the ceiling, the road's own limit
    out["after_high"] = plant.zone_speed_limits()
    out["changes"] = plant.vsl_changes
    out["log_v"] = list(plant.log["v_limit"])
    out["log_q_in_cmd"] = list(plant.log["q_in_cmd"])
    out["rho_zone"] = list(plant.log["rho_zone"])
    out["tts_up"] = plant.totals()["tts_up"]
    plant.close()
    return out


def test_speed_limit_is_set_on_every_lane_of_the_zone_and_held():
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
        r = ex.submit(_gantry_run).result()
    road = NetworkParams().speed_mainline
    assert r["initial"] == pytest.approx([road] * 3)
    assert r["rho0"] > 0  # vehicles crossed the zone in the warm-up
    assert r["after_low"] == pytest.approx([30.0 * KMH] * 3)
    assert r["held"] == pytest.approx([30.0 * KMH] * 3) and r["no_cmd"] == pytest.approx([30.0 * KMH] * 3)
    assert r["after_high"] == pytest.approx([road] * 3)  # 100 km/h is the road's own 27.78 m/s
    assert r["changes"] == 2
    assert r["log_v"] == pytest.approx([30.0 * KMH] * 3 + [road])
    assert r["log_q_in_cmd"][:2] == [0.0, 10.0] and math.isnan(r["log_q_in_cmd"][2])
    assert all(x > 0 for x in r["rho_zone"]) and r["tts_up"] > 0


def _inlet_case(name: str, tmp: str) -> Result:
    from cosim.study.sumo_compare import run_case

    return run_case(name, 1, 120.0, 30.0, tmp, None, {"vehicles": "sensed"}, "sumo-strong-waves-vsl")


@pytest.mark.parametrize("name", ["vsl-backstepping", "two-sided-backstepping"])
def test_inlet_controllers_run_on_the_vsl_scenario(name, tmp_path):
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
        r = ex.submit(_inlet_case, name, str(tmp_path)).result()
    s = r.summary
    assert s["complete"] and math.isfinite(s["v_limit_mean_kmh"]) and 30.0 - 1e-6 <= s["v_limit_min_kmh"] <= 100.0
    assert s["ttt_upstream_veh_h"] > 0 and math.isfinite(s["inlet_rms_veh_h"])
    case = json.loads((tmp_path / "case.json").read_text())
    assert case["plant_config"]["network"]["vsl_length"] == 250.0 and "vsl" in case["plant_config"]
    if name == "vsl-backstepping":  # the outlet holds q*: the meter's command is constant
        assert len(set(r.q_cmd.tolist())) == 1


def test_inflow_command_without_a_zone_is_refused():
    from cosim.sumo.plant import SumoPlant, SumoPlantConfig

    plant = SumoPlant(SumoPlantConfig())
    plant._running = True  # no SUMO needed: the check comes first
    with pytest.raises(ValueError, match="VSL zone"):
        plant._step_period(0.75, 30.0, q_in=0.7)
    plant._running = False


def test_compare_refuses_inlet_controllers_without_a_zone_in_one_line(tmp_path):
    from cosim.study.sumo_compare import compare

    with pytest.raises(ValueError, match="no VSL zone") as e:
        compare(["open-loop", "vsl-backstepping"], [1, 2], tmp_path, progress=False)
    assert "\n" not in str(e.value) and "sumo-ngsim-idm-hier-vsl" in str(e.value)  # the default's variant with a zone


# measured on the commit before the VSL option (run_case("backstepping", seed 1, T = 300 s, dt = 30 s,
# vehicles "all", the default scenario sumo-strong-waves)): the default plant must give the same run
BEFORE_VSL = {"ttt_net_veh_h": 30.59861111111111, "ttt_seg_veh_h": 18.46388888888889, "count_in": 235,
              "count_out": 211, "speed_var": 9.2921880689373, "fuel_net_g": 67381.68353, "arrived": 280,
              "ramp_queue_max": 22.066666666666666, "emergency_braking": 99, "throughput_veh_h": 2532.0}


def _default_case() -> dict:
    from cosim.study.sumo_compare import run_case

    return run_case("backstepping", 1, 300.0, 30.0, None, None, {"vehicles": "all"}, "sumo-strong-waves").summary


def test_default_scenario_run_is_bit_identical_to_before_the_vsl_option():
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as ex:
        s = ex.submit(_default_case).result()
    assert {k: s[k] for k in BEFORE_VSL} == BEFORE_VSL
    assert math.isnan(s["v_limit_mean_kmh"]) and s["ttt_upstream_veh_h"] > 0  # no zone; upstream still measured


def test_the_refusal_names_the_scenarios_own_vsl_variant():
    from cosim.study.sumo_compare import check_inlet, plant_config

    for name, variant in (("sumo-ngsim", "sumo-ngsim-vsl"), ("sumo-strong-waves", "sumo-strong-waves-vsl"),
                          ("sumo-ngsim-4l", "sumo-ngsim-4l-vsl"), ("sumo-ngsim-i80", "sumo-ngsim-i80-vsl"),
                          ("sumo-ngsim-idm", "sumo-ngsim-idm-vsl"), ("sumo-ngsim-idm-hier", "sumo-ngsim-idm-hier-vsl")):
        with pytest.raises(ValueError, match=f"use --scenario {variant} or"):
            check_inlet(["vsl-backstepping"], plant_config(name), name)
    check_inlet(["vsl-backstepping"], plant_config("sumo-ngsim-4l-vsl"), "sumo-ngsim-4l-vsl")  # has a zone: no error
