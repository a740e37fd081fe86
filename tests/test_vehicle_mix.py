"""A heterogeneous car population (``VehicleMix.variants``): seeded draw, route file, preset round trip,
refused inputs, and no change to the route files of mixes without variants."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from cosim.sumo.calibrate_segment import w99_jam_density
from cosim.sumo.plant import SumoPlantConfig
from sumo_net.demand import DemandParams, generate_departures, generate_typed_departures, write_routes
from sumo_net.vtypes import CarVariant, VehicleMix, VehicleType

TIMID = VehicleType(id="timid", minGap=6.0, cf_params=(("cc0", 6.0), ("cc1", 1.8), ("cc2", 8.0)))


def _mix(share=0.5, truck_share=0.0):
    car = VehicleType(minGap=4.0, cf_params=(("cc0", 4.0), ("cc1", 1.1), ("cc2", 8.0)))
    return VehicleMix(car=car, truck_share=truck_share, variants=(CarVariant(TIMID, share),))


def test_variant_shares_are_drawn_and_written(tmp_path):
    d = DemandParams(horizon=1800.0, seed=4, mix=_mix(0.3, truck_share=0.1))
    t, types = generate_typed_departures(d)["main"]
    share_truck = np.mean(types == "truck")
    share_timid = np.sum(types == "timid") / np.sum(types != "truck")
    assert 0.07 < share_truck < 0.13 and 0.25 < share_timid < 0.35
    assert set(types) == {"car", "timid", "truck"}
    text = write_routes(d, tmp_path / "r.rou.xml").read_text()
    assert text.count("<vType ") == 3 and 'vType id="timid"' in text and 'type="timid"' in text
    assert 'cc1="1.8"' in text and 'cc1="1.1"' in text


def test_variants_change_only_the_car_types():
    """The departure times and the truck draw are those of the same mix without variants."""
    with_v = DemandParams(horizon=1200.0, seed=7, mix=_mix(0.5, truck_share=0.2))
    without = replace(with_v, mix=replace(with_v.mix, variants=()))
    a, b = generate_departures(with_v), generate_departures(without)
    for k in ("main", "ramp"):
        assert np.array_equal(a[k][0], b[k][0]) and np.array_equal(a[k][1], b[k][1])
    t, types = generate_typed_departures(without)["main"]
    assert set(types) <= {"car", "truck"}


def test_same_seed_same_file_other_seed_other_draw(tmp_path):
    d = DemandParams(horizon=600.0, seed=1, mix=_mix())
    assert write_routes(d, tmp_path / "a.xml").read_text() == write_routes(d, tmp_path / "b.xml").read_text()
    other = generate_typed_departures(replace(d, seed=2))["main"][1]
    assert list(other) != list(generate_typed_departures(d)["main"][1])


def test_preset_round_trip_and_jam_density():
    cfg = SumoPlantConfig()
    cfg = replace(cfg, demand=replace(cfg.demand, mix=_mix(0.5)))
    back = SumoPlantConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back == cfg and back.demand.mix.variants[0].vtype == TIMID
    # a standing queue: half at 5 + 4 m, half at 5 + 6 m spacing -> 3 lanes / 10 m
    assert w99_jam_density(cfg) == pytest.approx(0.3)
    assert "variants" not in SumoPlantConfig().to_dict()["demand"]["mix"]  # old presets keep their files
    idm = VehicleType(id="idm", carFollowModel="IDM", minGap=2.0, cf_params=(("delta", 4.0),))
    mixed = replace(cfg, demand=replace(cfg.demand, mix=replace(cfg.demand.mix, variants=(CarVariant(idm, 0.5),))))
    assert w99_jam_density(mixed) == pytest.approx(3 / (0.5 * 9.0 + 0.5 * 7.0))  # IDM: length + minGap


@pytest.mark.parametrize(
    "make, msg",
    [
        (lambda: CarVariant(TIMID, 0.0), "share"),
        (lambda: CarVariant(TIMID, 1.5), "share"),
        (lambda: CarVariant(TIMID, "0.5"), "share"),
        (lambda: VehicleMix(variants=(CarVariant(TIMID, 0.6), CarVariant(replace(TIMID, id="t2"), 0.6))), "sum"),
        (lambda: VehicleMix(variants=(CarVariant(replace(TIMID, id="car"), 0.5),)), "distinct"),
        (lambda: VehicleMix(variants=(TIMID,)), "CarVariant"),
    ],
)
def test_bad_variants_are_refused(make, msg):
    with pytest.raises(ValueError, match=msg):
        make()


def test_bad_variant_in_a_preset_is_refused():
    d = SumoPlantConfig().to_dict()
    d["demand"]["mix"]["variants"] = [{"vtype": {"id": "x"}, "shares": 0.5}]
    with pytest.raises(ValueError, match="car variant"):
        SumoPlantConfig.from_dict(d)


# ------------------------------------------------------------------ the speed-limit bottleneck (network)
def test_speed_bottleneck_sets_only_the_down_edge(tmp_path):
    import xml.etree.ElementTree as ET

    from sumo_net.network import EDGE_DOWN, NetworkParams, write_plain_xml

    files = write_plain_xml(NetworkParams(bottleneck_lanes=3, speed_bottleneck=11.0), tmp_path)
    speeds = {e.get("id"): float(e.get("speed")) for e in ET.parse(files.edges).getroot()}
    assert speeds[EDGE_DOWN] == 11.0
    assert all(v == pytest.approx(27.78) for k, v in speeds.items() if k not in (EDGE_DOWN, "ramp", "ramp_out"))
    default = NetworkParams()
    assert "speed_bottleneck" not in default.to_dict()  # the presets without it keep their files
    assert NetworkParams(**NetworkParams(speed_bottleneck=11.0).to_dict()).speed_bottleneck == 11.0
    for bad in (-1.0, float("nan"), 100.0):
        with pytest.raises(ValueError, match="speed_bottleneck"):
            NetworkParams(speed_bottleneck=bad)
