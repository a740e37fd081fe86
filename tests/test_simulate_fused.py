"""The compiled closed loop (cosim.simulate._fused_loop, models._arz_numba.affine_loop) gives the Python
loop's numbers bit for bit, and the plant's own errors where a run fails."""

import numpy as np
import pytest

from cosim.controllers import controller_names, make_controller
from cosim.scenarios import get_scenario
from cosim.simulate import simulate
from models.arz import PlantBlowUp


def _same(a, b):
    for k in ("t", "rho", "v", "q_cmd", "q_out", "rel_norm"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert a.meta == b.meta


CONTROLLERS = [c for c in ("backstepping", "open-loop", "backstepping-numerical", "no-kernels", "pino-kernels")
               if c in controller_names()]


@pytest.mark.parametrize("scenario", ["paper-nominal", "demand-high", "ngsim-calibrated"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_compiled_loop_equals_python_loop(scenario, controller):
    sc = get_scenario(scenario, T=120.0)
    fused = simulate(sc, make_controller(controller, sc))
    assert fused.timings["compiled_steps"] == fused.timings["steps"] > 0
    python = simulate(sc, make_controller(controller, sc), compiled=False)
    assert python.timings["compiled_steps"] == 0
    _same(fused, python)


def test_saturated_commands_are_counted_the_same():
    sc = get_scenario("paper-nominal", T=120.0)
    sc = sc.with_(q_min=0.98 * sc.eq.q_star, q_max=1.02 * sc.eq.q_star)
    fused = simulate(sc, make_controller("backstepping", sc))
    python = simulate(sc, make_controller("backstepping", sc), compiled=False)
    _same(fused, python)
    assert fused.meta["limited_steps"] > 0


def test_the_python_loop_takes_over_where_the_plant_fails():
    """Outlet held far below q*: the road fills up to the jam density and the plant stops with its own
    error, at the same step on both paths."""
    import cosim.simulate as S

    sc = get_scenario("paper-nominal", T=300.0)
    sc = sc.with_(q_max=0.9 * sc.eq.q_star)  # jams the last cell after about 23 s (144 control periods)
    done = []
    fused = S._fused_loop

    def spy(*args, **kw):
        out = fused(*args, **kw)
        done.append(out[0])
        return out

    errors = []
    S._fused_loop = spy
    try:
        for compiled in (True, False):
            with pytest.raises(PlantBlowUp) as e:
                simulate(sc, make_controller("backstepping", sc), compiled=compiled)
            errors.append(str(e.value))
    finally:
        S._fused_loop = fused
    assert done[0] > 100 and len(done) == 1  # the compiled loop ran until the failing step; compiled=False never enters it
    assert errors[0] == errors[1]
    assert "jam density" in errors[0] or "admissible" in errors[0], errors[0]


def test_linear_plant_and_other_controllers_keep_the_python_loop():
    sc = get_scenario("paper-nominal", T=30.0)
    assert simulate(sc.with_(plant="linear"), make_controller("backstepping", sc)).timings["compiled_steps"] == 0
    assert simulate(sc, make_controller("pi", sc)).timings["compiled_steps"] == 0
