"""The controller registry (cosim/controllers.py) as data: every entry is built and run on every plant it
claims; the defaults of the commands come from its groups."""

import numpy as np
import pytest

from cosim.controllers import REGISTRY, ZONE_ACTUATORS, controller_names, controllers_in, make_controller
from cosim.scenarios import get_scenario
from cosim.simulate import simulate
from models.measurement import Measurement

AVAILABLE = controller_names()
PDE_CASES = [(n, p) for n in AVAILABLE for p in REGISTRY[n].plants if p in ("nonlinear", "linear")]


def test_entries_are_well_formed():
    for n, e in REGISTRY.items():
        assert e.name == n and e.kind in ("model-based", "baseline", "operator", "inlet", "learned") and e.description
        assert set(e.actuators) <= {"inlet", "outlet", "gantries", "limits"} and e.actuators
        assert set(e.plants) <= {"nonlinear", "linear", "sumo"} and e.plants
        assert (e.weights is not None) == (e.kind in ("operator", "learned"))
        assert bool(set(e.actuators) & ZONE_ACTUATORS) == (e.kind == "inlet")
        assert not {"gantries", "limits"} & set(e.actuators) or e.plants == ("sumo",)  # the PDE plants have no gantry
        assert e.groups <= {"compare", "sumo-compare", "sumo-vsl"}
        if e.groups & {"sumo-compare", "sumo-vsl"}:
            assert "sumo" in e.plants


@pytest.mark.parametrize("name,plant", PDE_CASES, ids=[f"{n}-{p}" for n, p in PDE_CASES])
def test_every_entry_runs_on_every_pde_plant_it_claims(name, plant):
    sc = get_scenario("paper-nominal", plant=plant, T=20.0)
    ctrl = make_controller(name, sc)
    r = simulate(sc, ctrl)
    assert np.isfinite(r.rho).all() and np.isfinite(r.q_out).all()
    assert r.controller == ctrl.name
    inlet = "inlet" in REGISTRY[name].actuators
    assert (r.q_in_cmd is not None) == inlet


def test_sumo_entries_build_on_the_segment_and_command_the_meter():
    """Every entry claiming the SUMO plant is built on the segment's design model and limited to the
    meter's outflow range (a full SUMO run of each: tests/test_sumo_integration.py and the main job)."""
    from cosim.study.sumo_compare import GANTRY_SCENARIO, VSL_SCENARIO, build_controller, design_scenario, plant_config
    from cosim.sumo.runner import plant_actuators

    design, config = design_scenario(), plant_config()
    lo, hi = config.meter.outflow_range()
    x = (np.arange(int(round(design.L / config.sensing.dx))) + 0.5) * config.sensing.dx
    eq = design.eq
    m = Measurement(0.0, x, np.full(x.size, eq.rho_star * 1.1), np.full(x.size, eq.v_star * 0.9),
                    np.full(x.size, eq.rho_star * 1.1 * eq.v_star * 0.9), eq.q_star)
    from models.operators.box import OutOfBoxError

    vsl_config = plant_config(VSL_SCENARIO)  # the default scenario with its VSL zone
    gantry_config = plant_config(GANTRY_SCENARIO)  # ... and gantries inside the segment
    for n in AVAILABLE:
        e = REGISTRY[n]
        if "sumo" not in e.plants:
            with pytest.raises(ValueError, match="not applicable to the SUMO plant"):
                build_controller(n, design, config)
            continue
        zoned = gantry_config if "gantries" in e.actuators else vsl_config
        try:
            build_controller(n, design, config if e.kind != "inlet" else zoned)
        except OutOfBoxError:  # an operator whose training box does not hold this segment's design model
            assert e.kind == "operator"
            continue
        if e.kind == "inlet":  # a speed limit needs a VSL zone in the network (gantries: gantries too)
            with pytest.raises(ValueError, match="no VSL zone" if "gantries" not in e.actuators else "has none"):
                build_controller(n, design, config)
            if "gantries" in e.actuators:
                with pytest.raises(ValueError, match="commands gantries inside the segment"):
                    build_controller(n, design, vsl_config)
            cmd = build_controller(n, design, zoned).command(0.0, m)
            assert set(cmd) <= set(plant_actuators(zoned.network)) and "outlet" in cmd, n
            assert "gantries" not in e.actuators or {"gantry1", "gantry2", "gantry3"} <= set(cmd), n
            assert "limits" not in e.actuators or {"inlet_limit", "gantry1_limit"} <= set(cmd) or \
                zoned is vsl_config, n
            q = cmd["outlet"]
        else:
            q = build_controller(n, design, config).command(0.0, m)
        assert max(lo, 0.0) - 1e-12 <= q <= hi + 1e-12, n


def test_defaults_come_from_the_groups():
    from cosim.study.sumo_compare import DEFAULT_CONTROLLERS

    assert "alinea" not in controllers_in("compare") and "alinea" in DEFAULT_CONTROLLERS
    assert list(DEFAULT_CONTROLLERS) == controllers_in("sumo-compare", "sumo")
    assert not set(DEFAULT_CONTROLLERS) & {n for n, e in REGISTRY.items() if e.kind == "inlet"}  # need a VSL zone
    from cosim.study.sumo_compare import default_controllers, plant_config

    assert default_controllers(plant_config()) == list(DEFAULT_CONTROLLERS)  # no zone: the main job's set
    with_zone = default_controllers(plant_config("sumo-ngsim-i80-vsl"))
    assert with_zone[: len(DEFAULT_CONTROLLERS)] == list(DEFAULT_CONTROLLERS)
    assert "specialist" in with_zone and "specialist" not in DEFAULT_CONTROLLERS
    assert "pi-alinea" in DEFAULT_CONTROLLERS  # the meter's baseline from practice: on every plant


def test_unknown_and_uninstalled_controllers_are_refused(monkeypatch):
    import cosim.controllers as C

    with pytest.raises(ValueError, match="unknown controller 'lqr'"):
        make_controller("lqr", get_scenario("paper-nominal"))
    monkeypatch.setattr(C, "WEIGHTS_DIR", C.WEIGHTS_DIR / "nowhere")
    assert "no-kernels" not in C.controller_names()
    with pytest.raises(FileNotFoundError, match="weights file .* is missing"):
        make_controller("no-kernels", get_scenario("paper-nominal"))


def test_every_default_group_member_applies_to_the_plants_of_its_group():
    """`cosim compare` and the main job's PDE tables build every "compare" entry on the PDE plants; the SUMO
    groups build theirs on SUMO: a member that cannot run there would stop the main job."""
    for n, e in REGISTRY.items():
        if "compare" in e.groups:
            assert {"nonlinear", "linear"} & set(e.plants), n
        if e.groups & {"sumo-compare", "sumo-vsl"}:
            assert "sumo" in e.plants, n
