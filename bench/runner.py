"""Benchmarks of the core, all measured in one run so that ratios are meaningful.

`python -m bench [--json] [--quick]` or `cosim bench --json`. Times are medians of repeats, in seconds.
JIT compilation (numba) and caches are warmed before timing.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time


def _median_time(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def run_bench(quick: bool = False) -> dict:
    import numpy as np  # noqa: PLC0415

    from cosim.controllers import make_controller  # noqa: PLC0415
    from cosim.scenarios import get_scenario  # noqa: PLC0415
    from cosim.simulate import make_plant, simulate  # noqa: PLC0415
    from models.kernels import closed_form, closed_form_outlet, numerical_kernels  # noqa: PLC0415

    rep_k = 5 if quick else 20
    sc = get_scenario("paper-nominal")
    model = sc.model
    out: dict = {"machine": {"python": sys.version.split()[0], "platform": platform.platform(),
                             "cpus": os.cpu_count()}, "quick": quick}
    # kernel solves
    ks = {}
    for N in (50, 100, 200):
        numerical_kernels(model, N)
        ks[str(N)] = _median_time(lambda: numerical_kernels(model, N), rep_k)
    out["kernel_solve_s"] = ks
    x = (np.arange(100) + 0.5) * 5.0
    out["closed_form_outlet_eval_s"] = _median_time(lambda: closed_form_outlet(model, x), 200)
    out["closed_form_grid_eval_s_N100"] = _median_time(lambda: closed_form(model, 100), 50)
    # per-step controller cost on a nonlinear-plant measurement
    plant = make_plant(sc)
    from cosim.simulate import initial_state  # noqa: PLC0415

    m = plant.measure(initial_state(sc, plant))
    per = {}
    for name in ("open-loop", "backstepping", "backstepping-numerical", "pi"):
        c = make_controller(name, sc)
        c.command(0.0, m)
        n = 2000
        t0 = time.perf_counter()
        for k in range(n):
            c.command(k * 0.1, m)
        per[name] = (time.perf_counter() - t0) / n
    out["controller_step_s"] = per
    # closed loops
    loops = {}
    for nx in (100, 400):
        s = sc.with_(nx=nx, T=300.0)
        simulate(s.with_(T=5.0), make_controller("backstepping", s))  # warm JIT and caches
        reps = 1 if (quick or nx == 400) else 3
        walls = [simulate(s, make_controller("backstepping", s)).timings for _ in range(reps)]
        loops[f"nonlinear_nx{nx}"] = {"wall_s": statistics.median(w["wall_s"] for w in walls),
                                      "steps": walls[0]["steps"]}
    s = sc.with_(nx=100, T=300.0, plant="linear")
    simulate(s.with_(T=5.0), make_controller("backstepping", s))
    loops["linear_nx100"] = {"wall_s": simulate(s, make_controller("backstepping", s)).timings["wall_s"]}
    out["closed_loop_300s"] = loops
    out["ratios"] = {
        "kernel_solve_N100_over_closed_form_outlet": ks["100"] / out["closed_form_outlet_eval_s"],
        "kernel_solve_N100_over_backstepping_step": ks["100"] / per["backstepping"],
    }
    return out


def main(argv: list[str] | None = None) -> int:
    import argparse  # noqa: PLC0415

    ap = argparse.ArgumentParser(prog="python -m bench")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    rep = run_bench(args.quick)
    print(json.dumps(rep, indent=None if args.json else 2))
    return 0
