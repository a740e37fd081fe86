"""SUMO scenarios as data (cosim/sumo/scenarios.py): a variant names its base and the config entries
that differ; the merged config is the one the plant runs."""

import json

import pytest

from cosim.sumo.scenarios import load_sumo_scenario, read_scenario, scenario_calibration, scenario_names


def test_the_variants_are_their_base_with_the_overrides():
    base = load_sumo_scenario("sumo-ngsim-idm")
    vsl = load_sumo_scenario("sumo-ngsim-idm-vsl")
    gantries = load_sumo_scenario("sumo-ngsim-idm-gantries")
    assert vsl.network.vsl_length == 250.0 and not base.network.has_vsl and base.network.gantries == ()
    assert gantries.network.gantries == (250.0, 500.0, 750.0)
    # the zones' authority chosen by the speed-limit frontier (inlet) and the gantries' frontier: 50 km/h
    assert vsl.vsl.v_min == pytest.approx(50 / 3.6) and gantries.vsl == vsl.vsl
    assert len(base.demand.mix.variants) == 99  # the calibrated drivers (the car type and 99 variants), stored once
    assert vsl.demand == base.demand and gantries.demand == base.demand
    d = read_scenario("sumo-ngsim-idm-gantries")
    assert d["base"] == "sumo-ngsim-idm-vsl" and d["drivers"] == read_scenario("sumo-ngsim-idm")["drivers"]
    assert scenario_calibration("sumo-ngsim-idm-gantries").name == "sumo-ngsim-idm_calibration.json"
    assert "sumo-ngsim-idm-gantries" in scenario_names()


def test_a_user_variant_of_a_file_beside_it(tmp_path):
    (tmp_path / "mine.json").write_text(json.dumps({"base": "sumo-ngsim-idm", "overrides": {"warmup": 900.0}}))
    (tmp_path / "mine-slow.json").write_text(json.dumps(
        {"base": "mine.json", "overrides": {"network": {"speed_bottleneck": 12.0}}}))
    c = load_sumo_scenario(str(tmp_path / "mine-slow.json"))
    assert c.warmup == 900.0 and c.network.speed_bottleneck == 12.0
    assert c.network.lanes == load_sumo_scenario("sumo-ngsim-idm").network.lanes


@pytest.mark.parametrize("doc, needle", [
    ({"base": "sumo-ngsim-idm", "overrides": {"network": {"lanez": 3}}}, "lanez"),
    ({"base": "sumo-ngsim-idm", "overrides": {"warmpu": 1.0}}, "warmpu"),
    ({"base": "sumo-ngsim-idm", "overrides": [1]}, "'overrides' must be an object"),
    ({"base": "sumo-ngsim-idm", "config": {}}, "not both"),
    ({"base": "nowhere"}, "nowhere"),
    ({"base": "loop.json"}, "loops"),
])
def test_a_bad_variant_is_refused_naming_what_is_wrong(tmp_path, doc, needle):
    f = tmp_path / "loop.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=needle):
        load_sumo_scenario(str(f))
