"""The optional sensing window of the PDE closed loop (cosim.simulate): off by default (the plant's
measurement as it is), and with a window the controller sees Edie averages of the last periods."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.controllers import make_controller
from cosim.scenarios import get_scenario
from cosim.simulate import SensingWindow, simulate


class _Recording:
    """Wraps a controller and keeps every measurement it is given."""

    def __init__(self, inner):
        self.inner = inner
        self.seen = []
        self.name = getattr(inner, "name", "recording")

    def reset(self):
        self.seen.clear()
        self.inner.reset()

    def command(self, t, m):
        self.seen.append(m)
        return self.inner.command(t, m)


def _scenario():
    return get_scenario("paper-nominal").with_(T=60.0)


def _arrays(r):
    return (r.t, r.rho, r.v, r.q_cmd, r.q_out, r.rel_norm)


def test_off_by_default_and_a_one_period_window_change_nothing():
    sc = _scenario()
    base = simulate(sc, make_controller("backstepping", sc))
    off = simulate(sc, make_controller("backstepping", sc), sensing_window=None)
    one = simulate(sc, make_controller("backstepping", sc), sensing_window=base.timings["dt"])
    for a, b, c in zip(_arrays(base), _arrays(off), _arrays(one)):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
    assert "sensing_window_periods" not in base.meta and one.meta["sensing_window_periods"] == 1


def test_the_controller_sees_edie_averages_of_the_last_periods():
    sc = _scenario()
    dt = simulate(sc, make_controller("open-loop", sc)).timings["dt"]
    k = 5
    rec = _Recording(make_controller("backstepping", sc))
    r = simulate(sc, rec, sensing_window=k * dt)
    assert r.meta["sensing_window_periods"] == k
    for step in (0, 2, k - 1, k, 20, len(rec.seen) - 1):
        m = rec.seen[step]
        lo = max(0, step - k + 1)
        rho = r.rho[lo:step + 1].mean(axis=0)
        q = (r.rho[lo:step + 1] * r.v[lo:step + 1]).mean(axis=0)
        np.testing.assert_allclose(m.rho, rho, rtol=1e-12)
        np.testing.assert_allclose(m.q, q, rtol=1e-12)
        np.testing.assert_allclose(m.v, q / rho, rtol=1e-12)
        assert m.t == pytest.approx(r.t[step])
    # the averaged measurement lags the state, so the commands differ from the unwindowed loop
    plain = simulate(sc, make_controller("backstepping", sc))
    assert not np.array_equal(plain.q_cmd, r.q_cmd)


def test_bad_windows_are_refused():
    sc = _scenario()
    with pytest.raises(ValueError, match="sensing window"):
        simulate(sc, make_controller("open-loop", sc), sensing_window=-1.0)
    with pytest.raises(ValueError, match="at least one control period"):
        SensingWindow(0)


@pytest.mark.parametrize("argv, option", [
    (["sumo", "--window", "0"], "--window 0"),
    (["sumo", "--window", "900"], "--window 900"),
    (["sumo", "--dt", "5.2"], "--dt 5.2"),
    (["pde", "--sensing-window", "-3"], "--sensing-window -3"),
])
def test_bad_window_options_exit_2_with_one_line(argv, option, capsys):
    from cosim.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0]


@pytest.mark.parametrize("argv, source", [([], "detectors"), (["--vehicles", "all"], "trajectories"),
                                          (["--sensing", "trajectories"], "trajectories")])
def test_cosim_sumo_senses_by_detectors_unless_trajectories_are_needed(argv, source, monkeypatch, tmp_path):
    """`cosim sumo` keeps no trajectories: in the sensed mode SUMO's cell detectors aggregate the cells
    (the same Edie fields, tests/test_sumo_detector_sensing.py); --vehicles all reads every vehicle."""
    import cosim.cli.sumo as cli_sumo
    from cosim.cli import main
    from cosim.sumo.plant import SensingParams

    seen = {}

    class Stop(Exception):
        pass

    def fake_run_case(name, seed, T, dt, out_dir, calibration, plant, scenario):
        seen.update(plant)
        raise Stop

    monkeypatch.setattr(cli_sumo, "run_case", fake_run_case)
    with pytest.raises(Stop):
        main(["sumo", "--duration", "60", "--out", str(tmp_path), *argv])
    assert seen.get("sensing", SensingParams()).source == source
