"""SUMO integration checks against SUMO's own detectors and the actuation's sign and size.

Two 600 s open-loop runs (300 s warm-up) with commanded outflows 0.75 and 0.85 veh/s (metering rates
0.20 and 0.10 veh/s), run at the same time in two spawned processes:

- mass consistency: the vehicles counted by SUMO's induction loops (e1 detectors on every lane at
  x = 0 and x = L, aggregated by SUMO per control period) equal the plant's crossing counts, and the
  Edie flow of the first / last 25 m cell integrated over the run (the controller's measurement)
  equals them within 3 %;
- actuation: the achieved mean outflow at x = L differs between the two runs by about the commanded
  difference (0.10 veh/s) and the ramp flow by the opposite amount, with the bottleneck discharge
  unchanged. Over 600 s the mean outflow of a run scatters by about 0.03 veh/s around the command
  (stop-and-go waves crossing x = L, the merge's capacity varying): for seeds 4, 5, 6 the outflow
  difference was 0.127, 0.067 and 0.112 veh/s, the ramp-flow difference -0.100 each time.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("libsumo")

from cosim.loop import Result  # noqa: E402
from cosim.sumo.metering import MeterParams  # noqa: E402
from cosim.sumo.plant import SumoPlantConfig  # noqa: E402
from cosim.sumo.runner import run_sumo  # noqa: E402
from models.control import ConstantOutflow  # noqa: E402
from sumo_net.demand import DemandParams, DemandProfile  # noqa: E402

WARMUP, T, DT = 300.0, 600.0, 30.0
COMMANDS = (0.75, 0.85)

pytestmark = pytest.mark.slow


def config() -> SumoPlantConfig:
    # a deep queue (4320 veh/h for the warm-up): the segment end stays congested at both commands, so the
    # merge, not the supply of the segment, limits the outflow
    demand = DemandParams(mainline=DemandProfile.step(1.2, 0.77, WARMUP), ramp=DemandProfile.constant(0.22))
    return SumoPlantConfig(demand=demand, warmup=WARMUP, meter=MeterParams(capacity=0.95))


def _run(q: float) -> Result:
    out = run_sumo(config(), ConstantOutflow(q), T=T, dt=DT, seed=4)
    return replace(out, extras={k: v for k, v in out.extras.items() if k not in ("rho_fine", "v_fine", "q_fine")})


@pytest.fixture(scope="module")
def runs() -> dict[float, Result]:
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=2, mp_context=ctx) as ex:
        futs = {q: ex.submit(_run, q) for q in COMMANDS}
        return {q: f.result(timeout=600) for q, f in futs.items()}


@pytest.mark.parametrize("q", COMMANDS)
def test_edie_fields_and_plant_counts_agree_with_sumo_induction_loops(runs, q):
    out = runs[q]
    s = out.summary
    assert s["complete"] and s["loop_period"] == DT
    n_in, n_out = s["loop_count_in"], s["loop_count_out"]
    assert n_out > 0.6 * q * T and n_in > 0.6 * q * T  # a few hundred vehicles each way
    # SUMO's loops and the plant's crossing counts: the same vehicles, to the few on a loop at an
    # interval boundary (the plant counts a vehicle when its front crosses, the loop when it has
    # passed completely, which in a stop takes a while)
    assert abs(s["count_in"] - n_in) <= max(3, 0.01 * n_in)
    assert abs(s["count_out"] - n_out) <= max(3, 0.01 * n_out)
    np.testing.assert_allclose(out.extras["loop_q_out"] * DT, out.q_out * DT, atol=4)
    np.testing.assert_allclose(out.extras["loop_q_in"] * DT, out.extras["q_in"] * DT, atol=4)
    # Edie flow of the first and last cell (what the controller sees) integrated over the run
    edie_in = float(np.sum(out.extras["q"][1:, 0]) * DT)
    edie_out = float(np.sum(out.extras["q"][1:, -1]) * DT)
    assert edie_in == pytest.approx(n_in, rel=0.03)
    assert edie_out == pytest.approx(n_out, rel=0.03)


def test_outflow_responds_to_the_metering_rate_with_the_commanded_sign_and_size(runs):
    lo, hi = runs[0.75], runs[0.85]
    np.testing.assert_allclose(lo.extras["rate_cmd"], 0.20)
    np.testing.assert_allclose(hi.extras["rate_cmd"], 0.10)
    d_cmd = 0.10
    d_out = hi.q_out.mean() - lo.q_out.mean()
    d_ramp = hi.extras["ramp_flow"].mean() - lo.extras["ramp_flow"].mean()
    assert d_out == pytest.approx(d_cmd, abs=0.04)  # more mainline outflow for the higher command
    assert d_ramp == pytest.approx(-d_cmd, abs=0.01)  # paid for by the ramp
    # the bottleneck discharges the same either way: outflow + ramp flow = C
    assert hi.extras["q_bottleneck"].mean() == pytest.approx(lo.extras["q_bottleneck"].mean(), abs=0.03)
    for out in (lo, hi):
        assert out.summary["tracking_total"]["bias"] == pytest.approx(0.0, abs=0.04)
        assert out.v[1:, -4:].mean() < 8.0  # the segment end congested: the merge limits the outflow
        assert out.extras["ramp_queue"].mean() > 5  # the meter, not the ramp demand, sets the ramp flow
