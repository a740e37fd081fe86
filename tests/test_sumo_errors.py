"""Error handling of the SUMO layer: missing binaries or library, SUMO refusing to start, networks
that cannot be built, and a run failing mid-way (partial result kept, saved, marked incomplete; the
plant closed cleanly so that the same process can run SUMO again)."""

from __future__ import annotations

import concurrent.futures
import json
import multiprocessing
import os
import stat
import sys

import numpy as np
import pytest

from cosim.loop import Result
from cosim.sumo.plant import SumoPlant, SumoPlantConfig, SumoStartError
from cosim.sumo.runner import SumoRunError, run_sumo
from models.control import ConstantOutflow
from sumo_net.demand import DemandParams, DemandProfile
from sumo_net.network import NetworkParams, build_network, find_binary


def _have_sumo() -> bool:
    try:
        find_binary("netconvert")
        import libsumo  # noqa: F401
        return True
    except (FileNotFoundError, ImportError):
        return False


needs_sumo = pytest.mark.skipif(not _have_sumo(), reason="SUMO (eclipse-sumo wheel, libsumo) not installed")


def tiny_config(**kw) -> SumoPlantConfig:
    """60 s warm-up, light demand: a run of a few control periods takes about a second."""
    demand = DemandParams(mainline=DemandProfile.constant(0.6), ramp=DemandProfile.constant(0.15))
    return SumoPlantConfig(demand=demand, warmup=60.0, **kw)


# ------------------------------------------------------------------------------ no SUMO run needed
def test_missing_netconvert_binary_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="netconvert could not be run"):
        build_network(NetworkParams(), tmp_path, netconvert=str(tmp_path / "no" / "netconvert"))


def test_sumo_binaries_not_found_anywhere(monkeypatch):
    monkeypatch.setitem(sys.modules, "sumo", None)  # the eclipse-sumo wheel "not installed"
    monkeypatch.setenv("PATH", "")
    with pytest.raises(FileNotFoundError, match="eclipse-sumo"):
        find_binary("netconvert")


def test_netconvert_failure_reports_its_messages(tmp_path):
    fake = tmp_path / "netconvert"
    fake.write_text("#!/bin/sh\necho 'Error: the edge geometry is broken' >&2\nexit 3\n")
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    with pytest.raises(RuntimeError, match=r"netconvert failed \(exit 3\)") as e:
        build_network(NetworkParams(), tmp_path / "net", netconvert=str(fake))
    assert "the edge geometry is broken" in str(e.value)


def test_impossible_geometry_is_refused_before_netconvert():
    # the ramp's last edge must reach from the parallel approach ((3 + 3) x 3.2 m = 19.2 m aside) to the merge
    with pytest.raises(ValueError, match="impossible geometry"):
        NetworkParams(meter_to_merge=15.0)
    with pytest.raises(ValueError, match="impossible geometry"):
        NetworkParams(lane_width=20.0)


def test_plant_reset_failing_in_netconvert_cleans_up():
    plant = SumoPlant(tiny_config(netconvert="/nonexistent/netconvert"))
    with pytest.raises(FileNotFoundError, match="netconvert could not be run"):
        plant.reset(0)
    work = plant.work_dir
    assert work is not None and not work.exists()  # the temporary work folder is gone
    assert not plant._running
    plant.close()  # idempotent


def test_missing_libsumo_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "libsumo", None)
    with pytest.raises(SumoStartError, match="libsumo is not installed"):
        SumoPlant(tiny_config()).reset(0)


def test_bad_plant_options_are_refused():
    with pytest.raises(ValueError, match="sumo_args"):
        SumoPlantConfig(sumo_args="--threads 2")
    with pytest.raises(ValueError, match="loop_period"):
        SumoPlantConfig(loop_period=0.0)
    with pytest.raises(ValueError, match="on_error"):
        run_sumo(tiny_config(), ConstantOutflow(0.75), T=60.0, dt=30.0, on_error="ignore")


# ------------------------------------------------------------------------------ SUMO in a child process
class FailingController:
    """Open loop that raises at t >= fail_at (a controller bug mid-run)."""

    name = "failing"

    def __init__(self, fail_at: float):
        self.fail_at = fail_at

    def reset(self) -> None:
        pass

    def command(self, t, m) -> float:
        if t >= self.fail_at:
            raise ZeroDivisionError("controller bug at t = %g s" % t)
        return 0.75


class SumoKiller(FailingController):
    """Closes SUMO behind the plant's back at t >= fail_at (SUMO dying mid-run): the next step fails
    inside libsumo."""

    name = "sumo-killer"

    def command(self, t, m) -> float:
        if t >= self.fail_at:
            import libsumo

            libsumo.close()
        return 0.75


def _describe(e: BaseException) -> dict:
    return {"type": type(e).__name__, "message": str(e),
            "partial": getattr(e, "partial", None), "cause": type(e.__cause__).__name__ if e.__cause__ else None}


def _error_scenarios(folder: str) -> dict:
    """Runs in a fresh process: each failure in turn, then a normal run in the same process."""
    res = {}
    corrupt = os.path.join(folder, "corrupt.add.xml")
    with open(corrupt, "w") as f:
        f.write('<additional>\n    <inductionLoop id="x" lane="seg_0" pos="10"\n')  # truncated XML
    for name, cfg in (("bad_option", tiny_config(sumo_args=("--no-such-option", "1"))),
                      ("missing_additional", tiny_config(sumo_args=("--additional-files", "/nonexistent/x.add.xml"))),
                      ("corrupt_additional", tiny_config(sumo_args=("--additional-files", corrupt)))):
        try:
            run_sumo(cfg, ConstantOutflow(0.75), T=60.0, dt=30.0, seed=0)
            res[name] = None
        except Exception as e:  # noqa: BLE001 - recorded for the test
            res[name] = _describe(e)
    for name, ctrl in (("controller", FailingController(60.0)), ("sumo_killed", SumoKiller(60.0))):
        out_dir = os.path.join(folder, name)
        try:
            run_sumo(tiny_config(), ctrl, T=150.0, dt=30.0, seed=0, out_dir=out_dir)
            res[name] = None
        except Exception as e:  # noqa: BLE001
            res[name] = _describe(e)
            res[name]["json"] = json.loads(open(os.path.join(out_dir, "sumo_result.json")).read())
            res[name]["npz_t"] = np.load(os.path.join(out_dir, "sumo_result.npz"))["t"]
    res["returned"] = run_sumo(tiny_config(), FailingController(30.0), T=90.0, dt=30.0, seed=0, on_error="return")
    res["after"] = run_sumo(tiny_config(), ConstantOutflow(0.75), T=60.0, dt=30.0, seed=0)
    return res


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory) -> dict:
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        return ex.submit(_error_scenarios, str(tmp_path_factory.mktemp("sumo_errors"))).result(timeout=300)


@needs_sumo
def test_sumo_refusing_to_start_is_a_clear_error(scenarios):
    e = scenarios["bad_option"]
    assert e["type"] == "SumoStartError"
    assert "SUMO failed to start" in e["message"] and "no-such-option" in e["message"]  # SUMO's own words
    e = scenarios["missing_additional"]
    assert e["type"] == "SumoStartError" and "/nonexistent/x.add.xml" in e["message"]
    e = scenarios["corrupt_additional"]
    assert e["type"] == "SumoStartError" and "corrupt.add.xml'" in e["message"]  # SUMO's message quotes the file


@needs_sumo
@pytest.mark.parametrize("name, cause", [("controller", "ZeroDivisionError"), ("sumo_killed", None)])
def test_run_failing_mid_way_keeps_and_saves_the_completed_periods(scenarios, name, cause):
    e = scenarios[name]
    assert e["type"] == "SumoRunError"
    assert "after 2 of 5 control periods" in e["message"]
    if cause:
        assert cause in e["message"] and "controller bug" in e["message"]
    p = e["partial"]
    s = p.summary
    assert s["complete"] is False and s["periods_done"] == 2 and s["periods_planned"] == 5
    assert s["error"] and s["error"] in e["message"]
    np.testing.assert_allclose(p.t, [0.0, 30.0, 60.0])
    assert p.rho.shape == (3, 40) and np.all(np.isfinite(p.rho))
    for k, a in (("q_cmd", p.q_cmd), ("q_out", p.q_out), ("ramp_flow", p.extras["ramp_flow"]),
                 ("loop_q_out", p.extras["loop_q_out"])):
        assert a.shape == (2,), k
    assert p.extras["t_fine"].size == 6 and p.extras["v_fine"].shape == (6, 40)
    assert np.isfinite(s["ttt_seg_veh_h"]) and s["ttt_seg_veh_h"] > 0
    assert "Traceback" in p.meta["error_traceback"]
    # saved, marked incomplete
    assert e["json"]["complete"] is False and e["json"]["summary"]["periods_done"] == 2
    np.testing.assert_allclose(e["npz_t"], [0.0, 30.0, 60.0])


@needs_sumo
def test_partial_result_can_be_returned_and_the_process_runs_sumo_again(scenarios):
    r = scenarios["returned"]
    assert r.summary["complete"] is False and r.summary["periods_done"] == 1
    assert r.summary["error"].startswith("ZeroDivisionError")
    ok = scenarios["after"]  # every failed plant was closed: libsumo starts a new simulation
    assert ok.summary["complete"] is True and ok.summary["error"] is None
    assert ok.t.shape == (3,) and ok.q_out.shape == (2,)


def test_sumo_run_error_pickles_with_its_partial_result():
    import pickle

    partial = Result({}, "hand", np.arange(2.0), np.zeros(3), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(1),
                     np.zeros(1), None, summary={"complete": False}, extras={"ramp_queue": np.ones(1)})
    e = pickle.loads(pickle.dumps(SumoRunError("failed after 1 of 3", partial)))
    assert str(e) == "failed after 1 of 3" and isinstance(e, RuntimeError)
    np.testing.assert_array_equal(e.partial.t, [0.0, 1.0])
    assert e.partial.summary == {"complete": False} and e.partial.extras["ramp_queue"].tolist() == [1.0]


@needs_sumo
def test_partial_result_crosses_the_process_boundary_of_run_sumo_isolated():
    from cosim.sumo.runner import run_sumo_isolated

    with pytest.raises(SumoRunError, match=r"after 1 of 3 control periods.*ZeroDivisionError") as e:
        run_sumo_isolated(tiny_config(), FailingController(30.0), T=90.0, dt=30.0, seed=0)
    p = e.value.partial
    assert p.summary["complete"] is False and p.summary["periods_done"] == 1
    assert p.q_out.shape == (1,) and p.t.shape == (2,)


def test_gui_without_a_display_is_refused(monkeypatch):
    from cosim.cli.sumo import _gui

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ValueError, match="--gui needs a display"):
        _gui()
    monkeypatch.setenv("DISPLAY", ":99")
    assert _gui() == {"backend": "traci", "gui": True}  # the wheel ships sumo-gui
