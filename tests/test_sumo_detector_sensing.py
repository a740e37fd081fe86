"""Sensing by SUMO's cell detectors (``SensingParams.source = "detectors"``): the same fields as the
project's Edie implementation on the same run, and the same simulation as without detectors."""

from __future__ import annotations

import concurrent.futures
import dataclasses
import multiprocessing
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("libsumo")

from sumo_marks import needs_sumo  # noqa: E402

from cosim.sumo.detector_compare import run_both  # noqa: E402
from cosim.sumo.metering import MeterParams  # noqa: E402
from cosim.sumo.plant import SensingParams, SumoPlantConfig  # noqa: E402
from cosim.sumo.runner import run_sumo_isolated  # noqa: E402
from models.control import ConstantOutflow  # noqa: E402
from sumo_net.demand import DemandParams, DemandProfile  # noqa: E402
from sumo_net.detectors import length_groups  # noqa: E402
from sumo_net.vtypes import DEFAULT_CAR, CarVariant, VehicleMix  # noqa: E402

pytestmark = needs_sumo

WARMUP = 300.0
T = 300.0
DT = 30.0


# three 5 m car types and 12 m trucks: the detectors of one length are shared (``length_groups``)
MIX = VehicleMix(truck_share=0.1, variants=tuple(
    CarVariant(dataclasses.replace(DEFAULT_CAR, id=f"car{k}", tau=tau), 0.3) for k, tau in ((1, 0.8), (2, 1.4))))


def short_config(source: str = "trajectories") -> SumoPlantConfig:
    """300 s warm-up (queue built by a 3600 veh/h mainline), then 2772 veh/h; ramp 792 veh/h."""
    demand = DemandParams(mainline=DemandProfile.step(1.0, 0.77, WARMUP), ramp=DemandProfile.constant(0.22), mix=MIX)
    return SumoPlantConfig(demand=demand, warmup=WARMUP, meter=MeterParams(capacity=0.95),
                           sensing=SensingParams(source=source))


def _both(work_dir: str) -> dict:
    r = run_both(short_config(), ConstantOutflow(0.75), T, DT, 0, __import__("pathlib").Path(work_dir))
    fd, ft = r.pop("fine")
    r.pop("signal")
    r["fine"] = ((fd.tts, fd.ttd), (ft.tts, ft.ttd))
    return r


def _tripinfo(folder) -> list[dict]:
    return sorted((e.attrib for e in ET.parse(folder / "output" / "tripinfo.xml").getroot().iter("tripinfo")),
                  key=lambda a: a["id"])


@pytest.fixture(scope="module")
def both(tmp_path_factory) -> dict:
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        return ex.submit(_both, str(tmp_path_factory.mktemp("both"))).result()


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    """The same seed and open-loop command sensed by the detectors and by the trajectories."""
    out = {}
    for source in ("detectors", "trajectories"):
        d = tmp_path_factory.mktemp(source)
        out[source] = (run_sumo_isolated(short_config(source), ConstantOutflow(0.75), T=T, dt=DT, seed=0, out_dir=d), d)
    return out


def _rel(a, b, floor):
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    m = np.abs(b) > floor
    return np.abs(a[m] - b[m]) / np.abs(b[m])


def test_detector_fields_equal_the_edie_fields_on_the_same_run(both):
    (rho_d, rho_t), (q_d, q_t), (v_d, v_t) = both["rho"], both["q"], both["v"]
    assert rho_d.shape == rho_t.shape == (int(T / DT) + 1, 40)
    # distance travelled: the same in every cell (SUMO's time-weighted speed x time on the detector)
    assert _rel(q_d, q_t, 1e-6).max() < 1e-5
    # time spent: the same in the interior cells; the first also holds the plant's 0.1 m junction lane
    # before x = 0, the last (queue at the merge) differs by up to a few per cent (docs/sumo.md)
    assert _rel(rho_d[:, 1:-1], rho_t[:, 1:-1], 1e-6).max() < 1e-3
    assert _rel(v_d[:, 1:-1], v_t[:, 1:-1], 1e-3).max() < 1e-3
    assert _rel(rho_d[:, 0], rho_t[:, 0], 1e-6).max() < 0.01
    assert _rel(rho_d[:, -1], rho_t[:, -1], 1e-6).max() < 0.05
    (tts_d, ttd_d), (tts_t, ttd_t) = both["fine"]
    # the fine 10 s cells: the same inside; the trajectories recorded from control start on and on [0, L]
    # only miss the first half step and the pieces crossing x = 0 and x = L
    assert _rel(tts_d[1:, 1:-1], tts_t[1:, 1:-1], 1e-3).max() < 1e-3
    assert _rel(ttd_d[1:, 1:-1], ttd_t[1:, 1:-1], 1e-3).max() < 1e-5
    # front crossings at x = 0 and x = L: SUMO's loops one vehicle length before them, the plant's counts
    assert np.array_equal(np.round(both["q_in"][0] * DT), np.round(both["q_in"][1] * DT))
    assert np.array_equal(np.round(both["q_out"][0] * DT), np.round(both["q_out"][1] * DT))
    tts_det, tts_plant = both["tts_seg"]
    assert abs(tts_det - tts_plant) < 0.005 * tts_plant


def test_one_detector_per_length_lane_and_cell(pair):
    groups = length_groups([(vt.id, vt.length) for vt in MIX.types()])
    assert groups == [("car", 5.0, "car car1 car2"), ("truck", 12.0, "truck")]
    d_dir = pair["detectors"][1]
    add = next(d_dir.rglob("cells.add.xml"))
    e2 = [e.attrib for e in ET.parse(add).getroot().iter("laneAreaDetector") if e.get("id").startswith("cell_")]
    lanes = short_config().network.lanes
    assert len(e2) == 2 * lanes * 40 and {e["vTypes"] for e in e2} == {"car car1 car2", "truck"}


def test_the_detector_mode_leaves_the_simulation_unchanged(pair):
    (det, d_dir), (tra, t_dir) = pair["detectors"], pair["trajectories"]
    assert np.array_equal(det.extras["signal_t"], tra.extras["signal_t"]) and np.array_equal(det.extras["signal_state"], tra.extras["signal_state"])
    a, b = _tripinfo(d_dir), _tripinfo(t_dir)
    assert [x["id"] for x in a] == [x["id"] for x in b] and len(a) > 100
    for x, y in zip(a, b):  # the detector mode writes SUMO's outputs at --precision 6, the other at 2 decimals
        for k in ("depart", "arrival", "duration", "routeLength", "timeLoss"):
            assert abs(float(x[k]) - float(y[k])) <= 0.0051, (x["id"], k)
    assert np.allclose(det.q_out, tra.q_out, rtol=0, atol=1e-12)
    for k in ("loop_q_in", "loop_q_out", "q_bottleneck", "ramp_flow", "ramp_queue", "q_in"):
        assert np.allclose(det.extras[k], tra.extras[k], rtol=0, atol=1e-12), k


def test_the_detector_mode_gives_the_fields_and_metrics_of_the_trajectories(pair):
    det, tra = pair["detectors"][0], pair["trajectories"][0]
    assert _rel(det.extras["q"], tra.extras["q"], 1e-6).max() < 1e-5
    assert _rel(det.rho[:, 1:-1], tra.rho[:, 1:-1], 1e-6).max() < 1e-3
    assert np.isfinite(det.extras["v_fine"][:, 1:-1]).all() and det.extras["rho_fine"].shape == tra.extras["rho_fine"].shape
    s, r = det.summary, tra.summary
    assert abs(s["ttt_seg_veh_h"] - r["ttt_seg_veh_h"]) < 0.005 * r["ttt_seg_veh_h"]
    assert s["count_out"] == r["count_out"] and s["arrived"] == r["arrived"]
    for k in ("waves_per_cell", "speed_var"):  # from the fine fields (the detectors' ends are the better ones)
        assert abs(s[k] - r[k]) <= 0.05 * abs(r[k]) + 1e-9, k


def test_detector_mode_refuses_what_it_cannot_give():
    with pytest.raises(ValueError, match="vehicles='sensed'"):
        SumoPlantConfig(vehicles="all", sensing=SensingParams(source="detectors"))
    with pytest.raises(ValueError, match="trajectory_range"):
        SumoPlantConfig(trajectory_range=(0.0, 100.0), sensing=SensingParams(source="detectors"))
    with pytest.raises(ValueError, match="sensing source"):
        SensingParams(source="loops")
    from cosim.sumo.runner import run_sumo

    with pytest.raises(ValueError, match="keep_trajectories"):
        run_sumo(short_config("detectors"), ConstantOutflow(0.75), T=T, dt=DT, keep_trajectories=True)


def test_default_config_digest_is_unchanged_by_the_option():
    assert "source" not in SumoPlantConfig().to_dict()["sensing"]
    d = dataclasses.replace(SumoPlantConfig(), sensing=SensingParams(source="detectors")).to_dict()
    assert d["sensing"]["source"] == "detectors"
    assert SumoPlantConfig.from_dict(d).sensing.source == "detectors"


def _both_drifting(work_dir: str) -> dict:
    """The same run with IDM cars whose headways drift (each car then has its own copy of its type)."""
    from calibration.cf_noise import HeadwayNoise  # noqa: PLC0415

    idm = tuple(CarVariant(dataclasses.replace(v.vtype, carFollowModel="IDM", cf_params=()), v.share)
                for v in MIX.variants)
    mix = dataclasses.replace(MIX, car=dataclasses.replace(MIX.car, carFollowModel="IDM", cf_params=()), variants=idm)
    cfg = dataclasses.replace(short_config(), demand=dataclasses.replace(short_config().demand, mix=mix),
                              driver_noise=HeadwayNoise(0.2, 5.0, 1.0))
    r = run_both(cfg, ConstantOutflow(0.75), T, DT, 0, __import__("pathlib").Path(work_dir))
    return {k: r[k] for k in ("rho", "q", "v")}


def test_detectors_count_cars_whose_headways_drift(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        r = ex.submit(_both_drifting, str(tmp_path)).result()
    (rho_d, rho_t), (q_d, q_t) = r["rho"], r["q"]
    assert np.nanmax(rho_t) > 0
    assert _rel(q_d, q_t, 1e-6).max() < 1e-5
    assert _rel(rho_d[:, 1:-1], rho_t[:, 1:-1], 1e-6).max() < 1e-3
