"""HOV lanes (``NetworkParams.hov_lanes``) and high-occupancy vehicles (``VehicleMix.hov_share``): the
network reserves the leftmost mainline lanes for vClass hov at the mainline speed, the demand draws HOV
twins of the cars, plants without them keep their files."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from sumo_net.demand import DemandParams, DemandProfile, generate_typed_departures, write_routes
from sumo_net.network import EDGE_ACC, EDGE_DOWN, EDGE_PRE, EDGE_RAMP, EDGE_SEG, EDGE_UP, NetworkParams, build_network
from sumo_net.vtypes import DEFAULT_CAR, HOV_SUFFIX, CarVariant, VehicleMix, hov_twin

sumolib = pytest.importorskip("sumolib")

from sumo_marks import needs_sumo  # noqa: E402  (shared skip mark)

NET = NetworkParams(lanes=5, bottleneck_lanes=5, hov_lanes=1, accel_length=100.0, speed_bottleneck=15.0)


@needs_sumo
def test_the_hov_lane_is_the_leftmost_on_every_mainline_edge_at_the_mainline_speed(tmp_path):
    net = sumolib.net.readNet(str(build_network(NET, tmp_path).net))
    for edge, hov in ((EDGE_UP, 4), (EDGE_SEG, 4), (EDGE_ACC, 5), (EDGE_PRE, 4), (EDGE_DOWN, 4)):
        lanes = net.getEdge(edge).getLanes()
        assert [ln.allows("passenger") for ln in lanes] == [i != hov for i in range(len(lanes))], edge
        assert lanes[hov].allows("hov") and lanes[0].allows("hov")  # HOVs may drive any lane
        assert lanes[hov].getSpeed() == pytest.approx(NET.speed_mainline), edge
    down = net.getEdge(EDGE_DOWN).getLanes()
    assert [round(ln.getSpeed(), 2) for ln in down[:4]] == [15.0] * 4  # the bottleneck slows the general lanes
    assert all(ln.allows("passenger") for ln in net.getEdge(EDGE_RAMP).getLanes())


@needs_sumo
def test_a_lane_drop_takes_the_right_lanes_and_keeps_the_hov_lane(tmp_path):
    p = replace(NET, bottleneck_lanes=4)
    net = sumolib.net.readNet(str(build_network(p, tmp_path).net))
    assert p.hov_lane_indices(EDGE_DOWN) == (3,)
    assert not net.getEdge(EDGE_DOWN).getLanes()[3].allows("passenger")
    cons = sorted((c.getFromLane().getIndex(), c.getToLane().getIndex())
                  for c in net.getEdge(EDGE_PRE).getOutgoing()[net.getEdge(EDGE_DOWN)])
    assert (4, 3) in cons  # HOV lane to HOV lane


def test_without_hov_lanes_the_network_dict_is_the_one_it_always_was():
    assert "hov_lanes" not in NetworkParams().to_dict() and NET.to_dict()["hov_lanes"] == 1
    assert "hov_share" not in VehicleMix().to_dict() and VehicleMix(hov_share=0.2).to_dict()["hov_share"] == 0.2


@pytest.mark.parametrize("kw, msg", [(dict(hov_lanes=5), "hov_lanes"), (dict(hov_lanes=-1), "hov_lanes"),
                                     (dict(hov_lanes=True), "hov_lanes"), (dict(hov_lanes=2, bottleneck_lanes=2), "hov_lanes")])
def test_bad_hov_lanes_are_refused(kw, msg):
    with pytest.raises(ValueError, match=msg):
        replace(NET, **kw)


@pytest.mark.parametrize("share", [-0.1, 1.5, float("nan"), True])
def test_bad_hov_shares_are_refused(share):
    with pytest.raises(ValueError, match="hov_share"):
        VehicleMix(hov_share=share)


def test_a_car_type_named_like_an_hov_twin_is_refused_only_when_there_are_twins():
    variant = CarVariant(replace(DEFAULT_CAR, id=DEFAULT_CAR.id + HOV_SUFFIX), 0.5)
    assert VehicleMix(variants=(variant,)).types()[1].id == DEFAULT_CAR.id + HOV_SUFFIX
    with pytest.raises(ValueError, match="distinct"):
        VehicleMix(variants=(variant,), hov_share=0.2)


def test_the_demand_draws_hov_twins_of_the_cars_and_leaves_other_mixes_alone(tmp_path):
    mix = VehicleMix(truck_share=0.1)
    d = DemandParams(mainline=DemandProfile.constant(2.0), horizon=3600.0, seed=3, mix=mix)
    with_hov = replace(d, mix=replace(mix, hov_share=0.25))
    plain, hov = generate_typed_departures(d), generate_typed_departures(with_hov)
    t0, types0 = plain["main"]
    t1, types1 = hov["main"]
    assert np.array_equal(t0, t1)  # the same departures, the HOV draw after every other draw
    twin = np.array([str(t).endswith(HOV_SUFFIX) for t in types1])
    assert np.array_equal(np.where(twin, [str(t)[: -len(HOV_SUFFIX)] if w else t for t, w in zip(types1, twin)],
                                   types1), types0)
    cars = types0 != mix.truck.id
    assert twin[cars].mean() == pytest.approx(0.25, abs=0.02) and not twin[~cars].any()  # trucks are never HOV
    assert [vt.id for vt in with_hov.mix.types()] == [mix.car.id, f"{mix.car.id}{HOV_SUFFIX}", mix.truck.id]
    assert hov_twin(mix.car).vClass == "hov" and hov_twin(mix.car).tau == mix.car.tau
    a = write_routes(d, tmp_path / "a.rou.xml").read_text()
    assert HOV_SUFFIX not in a and 'vClass="hov"' in write_routes(with_hov, tmp_path / "b.rou.xml").read_text()


def test_rates_past_six_lanes_worth_are_refused_as_veh_h():
    assert DemandProfile.constant(2.9).base == 2.9  # a five-lane mainline's demand
    with pytest.raises(ValueError, match="veh/h"):
        DemandProfile.constant(3.5)
