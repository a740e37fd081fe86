"""Benchmarks of the core, all measured in one run so that ratios are meaningful.

`python -m bench [--json] [--quick]` or `cosim bench --json` (bench/ holds the entry point, the search
scripts and the results). Times are medians of repeats, in seconds.
JIT compilation (numba) and caches are warmed before timing.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from cosim.controllers import controller_names, make_controller
from cosim.scenarios import get_scenario
from cosim.simulate import control_period, initial_state, make_plant, simulate
from cosim.study.robustness import load_study, run_study
from cosim.study.sumo_compare import plant_config, run_case
from cosim.sumo.metering import write_signal_replay
from cosim.sumo.scenarios import DEFAULT_SCENARIO
from models.jsonio import dumps
from models.kernels import closed_form, closed_form_outlet, numerical_kernels
from sumo_net.network import find_binary


def _median_time(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def run_bench(quick: bool = False) -> dict:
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
    out["loop_overhead"] = loop_overhead(sc, 1 if quick else 5)
    out["env_overhead"] = env_overhead(1 if quick else 5)
    out["gain_acquisition_s"] = bench_gain_acquisition(sc)
    out["study_throughput"] = bench_study_throughput(12 if quick else 120)
    out.update(_sumo_entries(quick))
    out["ratios"] = {
        "kernel_solve_N100_over_closed_form_outlet": ks["100"] / out["closed_form_outlet_eval_s"],
        "kernel_solve_N100_over_backstepping_step": ks["100"] / per["backstepping"],
    }
    return out


def _sumo_entries(quick: bool) -> dict:
    """``sumo``: the closed loop without trajectories (SUMO's cell detectors, what ``cosim sumo`` runs in
    the sensed mode); ``sumo_trajectory_sensing``: every vehicle read each step; their own costs."""
    T, repeat = (300.0, 1) if quick else (900.0, 3)
    det = bench_sumo(T, sensing="detectors", repeat=repeat)
    tra = bench_sumo(T, sensing="trajectories", repeat=repeat)
    return {"sumo": det, "sumo_trajectory_sensing": tra, "sumo_detectors_over_trajectory_sensing": _modes_ratio(det, tra),
            "sumo_plants": bench_plants(PLANT_REFERENCE, T=T, repeat=repeat)}


def _cpu_s(children: bool = False) -> float:
    """User + system CPU seconds of this process (or of its finished children) so far."""
    import resource  # lazy: resource is POSIX-only and `cosim --help` loads this module  # noqa: PLC0415

    u = resource.getrusage(resource.RUSAGE_CHILDREN if children else resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


PLANT_REFERENCE = "sumo-ngsim-i80"  # the W99 plant the default's cost is compared with


def bench_plants(reference: str, T: float = 900.0, repeat: int = 3, scenario: str | None = None) -> dict:
    """The default scenario's closed loop (exact backstepping, seed 1, ``T`` s after the warm-up) against
    ``reference``'s in the same run: ``repeat`` interleaved rounds (default plant, reference), a 60 s
    warm-up run of each first; medians of the wall times, real-time factors and their ratio (above 1: the
    default costs more per simulated second)."""

    names = {"default": scenario or DEFAULT_SCENARIO, "reference": reference}
    walls: dict[str, list[float]] = {k: [] for k in names}
    cpus: dict[str, list[float]] = {k: [] for k in names}
    horizon = {}
    with tempfile.TemporaryDirectory() as d:
        for k, sc in names.items():
            run_case("backstepping", 1, T=60.0, out_dir=str(Path(d) / f"warm-{k}"), scenario=sc)
        for r in range(repeat):
            for k, sc in names.items():
                c0, t0 = _cpu_s(), time.perf_counter()
                res = run_case("backstepping", 1, T=T, out_dir=str(Path(d) / f"{k}{r}"), scenario=sc)
                walls[k].append(time.perf_counter() - t0)
                cpus[k].append(_cpu_s() - c0)
                horizon[k] = res.meta["config"]["warmup"] + T
    wall = {k: statistics.median(v) for k, v in walls.items()}
    cpu = {k: statistics.median(v) for k, v in cpus.items()}
    return {"scenarios": names, "T_s": T, "repeat": repeat, "wall_s": wall, "cpu_s": cpu,
            "real_time_factor": {k: horizon[k] / wall[k] for k in names},
            "default_over_reference_wall": wall["default"] / wall["reference"],
            "default_over_reference_cpu": cpu["default"] / cpu["reference"]}


def bench_sumo_only(quick: bool = False) -> dict:
    """The SUMO entries of ``run_bench`` alone (``python -m bench --only sumo``)."""
    return {"machine": {"python": sys.version.split()[0], "platform": platform.platform(), "cpus": os.cpu_count()},
            "quick": quick, **_sumo_entries(quick)}


def _modes_ratio(det: dict, tra: dict) -> dict:
    """The closed loop's own cost with the detector sensing over that with the trajectory sensing (wall
    and CPU; above 1: the detector mode is slower in absolute terms, whatever its ratio to SUMO alone)."""
    try:
        return {"closed_loop_wall": det["wall_s"] / tra["wall_s"],
                "closed_loop_cpu": det["closed_loop_cpu_s"] / tra["closed_loop_cpu_s"],
                "sumo_alone_cpu": det["sumo_alone_cpu_s"] / tra["sumo_alone_cpu_s"]}
    except (KeyError, ZeroDivisionError):  # one of the two runs failed (its entry holds the error)
        return {"error": "a SUMO bench run failed"}


def loop_overhead(sc, repeat: int = 5) -> dict:
    """simulate() wall time over the bare plant steps of the same run (nonlinear, nx = 100, 300 s, exact
    backstepping): the same number of plant.advance calls at the same dt with a constant outflow, no
    measurement, no controller, no recording. ratio = loop / bare (1 = a loop that costs nothing; below
    1 when simulate runs its compiled loop, which also saves the Python call of each plant step).
    python_loop_ratio: the same with simulate(compiled=False) (the Python loop that perturbation
    wrappers, PI, ALINEA and the inlet laws use)."""

    s = sc.with_(nx=100, T=300.0)

    def bare() -> float:
        plant = make_plant(s)
        state = initial_state(s, plant)
        dt = control_period(s, plant, state)
        q = s.eq.q_star
        t0 = time.perf_counter()
        for _ in range(int(round(s.T / dt))):
            state = plant.advance(state, q, dt)
        return time.perf_counter() - t0

    def loop(python: bool = False) -> float:
        return simulate(s, make_controller("backstepping", s), compiled=not python).timings["wall_s"]

    bare(), loop(), loop(True)  # warm caches and JIT
    b = statistics.median(bare() for _ in range(repeat))
    w = statistics.median(loop() for _ in range(repeat))
    p = statistics.median(loop(True) for _ in range(repeat))
    return {"simulate_s": w, "bare_steps_s": b, "ratio": w / b, "python_loop_s": p, "python_loop_ratio": p / b}


def env_overhead(repeat: int = 5) -> dict:
    """One step of the gymnasium env (cosim/ARZ-v0, paper nominal, nx = 100, l2 reward, action 0 = q*)
    against the plant's own step (``PDEPlant.step`` at the same dt, the same outlet command), per step, over
    whole 300 s episodes (medians of `repeat` episodes, the env and the plant interleaved). ratio = env /
    plant step; ratio_with_measure: over the plant's step plus its ``measure()``, what any closed loop needs
    per period; ratio_within_episode: the env's steps before the last one (the last one also takes the
    episode's record, ``episode_end_s``); summary_read_s: reading the last step's info["summary"], which
    is computed then (the traffic indices over every cell and period), paid only by who reads it. At the
    default period (0.9 of the CFL limit: one plant substep
    per env step) and at a 1 s period (``period_1s``: several substeps per env step)."""
    from cosim.envs.core import ARZEnv  # lazy: gymnasium (the envs' import, 50 ms) only here; `cosim --help` loads cosim.bench  # noqa: PLC0415

    out = _env_overhead(ARZEnv("paper-nominal"), repeat)
    out["period_1s"] = _env_overhead(ARZEnv("paper-nominal", control_period=1.0), repeat)
    return out


def _env_overhead(env, repeat: int) -> dict:
    action = np.zeros(1, np.float32)

    def episode() -> tuple[float, float, float, float]:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(env.n - 1):
            env.step(action)
        t1 = time.perf_counter()
        info = env.step(action)[4]
        t2 = time.perf_counter()
        dict(info["summary"])
        return (t2 - t0) / env.n, (t1 - t0) / (env.n - 1), t2 - t1, time.perf_counter() - t2

    def plant(measure: bool) -> float:
        p = env.plant
        p.reset()
        q = {"outlet": env.sc.eq.q_star}
        t0 = time.perf_counter()
        for _ in range(env.n):
            p.step(q, env.dt)
            if measure:
                p.measure()
        return (time.perf_counter() - t0) / env.n

    episode(), plant(False), plant(True)  # warm caches and JIT
    rounds = [(episode(), plant(False), plant(True)) for _ in range(repeat)]
    e = statistics.median(r[0][0] for r in rounds)
    w = statistics.median(r[0][1] for r in rounds)
    end = statistics.median(r[0][2] for r in rounds)
    read = statistics.median(r[0][3] for r in rounds)
    b = statistics.median(r[1] for r in rounds)
    m = statistics.median(r[2] for r in rounds)
    return {"env_step_s": e, "env_step_within_episode_s": w, "episode_end_s": end, "summary_read_s": read, "plant_step_s": b,
            "plant_step_measure_s": m, "ratio": e / b, "ratio_with_measure": e / m, "ratio_within_episode": w / b,
            "steps": env.n, "control_period_s": env.dt}


def bench_gain_acquisition(sc) -> dict:
    """Cost to obtain the controller gains for a new parameter value: numerical kernel solve, closed
    form, and (when shipped) operator inference, each building the controller and its gains on 100 cells."""

    plant = make_plant(sc)
    m = plant.measure(initial_state(sc, plant))
    res = {}
    for name in ("backstepping-numerical", "backstepping", "no-kernels", "pino-kernels"):
        if name not in controller_names():
            continue

        def build(name=name):  # construct for this parameter value, gains on the grid, first command
            make_controller(name, sc).command(0.0, m)

        try:
            build()
        except Exception as e:  # noqa: BLE001  (an operator that cannot build is reported, not timed)
            res[name] = f"unavailable: {e}"
            continue
        res[name] = _median_time(build, 10)
    return res


def bench_sumo(T: float = 900.0, vehicles: str = "sensed", sensing: str = "trajectories", repeat: int = 3) -> dict:
    """Real-time factor of the default SUMO scenario with exact backstepping in the loop (libsumo),
    and, as this machine's reference in the same run, the SUMO binary alone on the configuration that
    run wrote (same network, demand, detectors and emission output; no TraCI) with the meter's signal
    of the closed loop replayed as a fixed-time program (``cosim.sumo.metering.write_signal_replay``:
    the same simulation, vehicle for vehicle): the ratio of the two is the cost of the closed loop
    over SUMO itself. Also timed: SUMO alone on the meter's shipped fixed program (the reference
    before the replay; the ramp then flows freely, which is cheaper for SUMO than a held queue).

    As for the other entries, the one-time costs of a process are paid before timing: a 60 s closed
    loop of the same configuration first (imports, JIT compilation, the controller's gains, the
    network: ``sumo_net.network.build_network`` converts a network once per process); its wall time is
    reported as ``warm_up_run_s`` beside the timed runs. Then ``repeat`` rounds of (closed loop, SUMO
    alone on its replayed signal, SUMO alone on the fixed program), interleaved so that a slow spell
    of the machine hits both sides; the times are the medians over the rounds (``rounds`` holds each
    round's), and ``closed_loop_over_sumo_alone`` is median wall / median SUMO alone.

    On a machine shared with other jobs the two sides see different loads, so the CPU times (this
    process plus its children, e.g. netconvert; the SUMO binary as a child) and their ratio are
    reported as well, with the load average before and after. vehicles: the plant's
    ``SumoPlantConfig.vehicles`` mode; sensing: its ``SensingParams.source`` ("detectors": SUMO's cell
    detectors aggregate the Edie cells, no vehicle is read per step, which the SUMO-alone run then
    evaluates too, since they are part of the configuration; "trajectories": every vehicle near the
    segment read each step).

    ``cosim bench`` reports ``sumo`` for the loop as ``cosim sumo`` runs it when no trajectories are
    requested (SUMO's cell detectors), ``sumo_trajectory_sensing`` for the loop that reads every
    vehicle each step (``--sensing trajectories``, what ``--vehicles all`` needs), each against SUMO
    alone on its own configuration, and ``sumo_detectors_over_trajectory_sensing`` the two closed
    loops' own costs (below 1: the detector loop is the cheaper one in absolute terms too)."""
    if not (isinstance(repeat, int) and repeat >= 1):
        raise ValueError(f"repeat must be a whole number >= 1, got {repeat!r}")
    load_before = os.getloadavg()
    rounds = []
    try:
        sens = replace(plant_config().sensing, source=sensing)
        plant = {"vehicles": vehicles, "sensing": sens}
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            run_case("backstepping", 1, T=60.0, out_dir=str(Path(d) / "warm"), plant=plant)
            warm = time.perf_counter() - t0
            for k in range(repeat):
                run_dir = Path(d) / f"run{k}"
                t0, c0, k0 = time.perf_counter(), _cpu_s(), _cpu_s(children=True)
                r = run_case("backstepping", 1, T=T, out_dir=str(run_dir), plant=plant)
                wall = time.perf_counter() - t0
                cpu_loop = _cpu_s() - c0 + _cpu_s(children=True) - k0
                horizon = r.meta["config"]["warmup"] + T
                replay = write_signal_replay(run_dir / "replay.add.xml", r.extras["signal_t"],
                                             r.extras["signal_state"], horizon + 1.0)
                cfg_text = (run_dir / "run.sumocfg").read_text()
                added = re.search(r'<additional-files value="([^"]*)"', cfg_text).group(1)
                cmd = [find_binary("sumo"), "-c", str(run_dir / "run.sumocfg"), "--end", f"{horizon:g}"]

                def alone_run(extra, cmd=cmd):
                    t1, k1 = time.perf_counter(), _cpu_s(children=True)
                    subprocess.run(cmd + extra, check=True, capture_output=True)
                    return time.perf_counter() - t1, _cpu_s(children=True) - k1

                # the closed loop's own signal replayed as a fixed-time program: the same simulation
                alone, cpu_alone = alone_run(["--additional-files", f"{added},{replay}"])
                fixed, _ = alone_run([])  # the meter's shipped fixed program (other traffic on the ramp)
                rounds.append({"wall_s": wall, "sumo_alone_s": alone, "sumo_alone_fixed_signal_s": fixed,
                               "closed_loop_cpu_s": cpu_loop, "sumo_alone_cpu_s": cpu_alone,
                               "closed_loop_over_sumo_alone": wall / alone})
    except Exception as e:  # noqa: BLE001
        return {"error": f"{type(e).__name__}: {e}"}

    def med(key):
        return statistics.median(x[key] for x in rounds)

    s = r.summary
    wall, alone, fixed = med("wall_s"), med("sumo_alone_s"), med("sumo_alone_fixed_signal_s")
    cpu_loop, cpu_alone = med("closed_loop_cpu_s"), med("sumo_alone_cpu_s")
    return {"controlled_s": T, "warmup_s": r.meta["config"].get("warmup", None), "vehicles": vehicles,
            "sensing": sensing, "repeat": repeat, "warm_up_run_s": warm,
            "wall_s": wall,
            "real_time_factor_incl_warmup": horizon / wall, "per_step_controller_s": s["per_step_controller_s"],
            "sumo_alone_s": alone, "sumo_alone_real_time_factor": horizon / alone,
            "closed_loop_over_sumo_alone": wall / alone,
            "sumo_alone_fixed_signal_s": fixed, "closed_loop_over_sumo_alone_fixed_signal": wall / fixed,
            "closed_loop_cpu_s": cpu_loop, "sumo_alone_cpu_s": cpu_alone,
            "closed_loop_over_sumo_alone_cpu": cpu_loop / cpu_alone if cpu_alone > 0 else float("nan"),
            "rounds": rounds,
            "load_average_1min_before_after": [load_before[0], os.getloadavg()[0]]}


def bench_study_throughput(n_runs: int = 40) -> dict:
    """Runs per minute of a study of n independent PDE runs: serial in-process vs 2 local Dask process
    workers (cluster start-up and worker warm-up timed apart; both sides warmed before timing)."""

    factors = [round(0.5 + 1.5 * k / (n_runs - 1), 6) for k in range(n_runs)]
    text = ("[study]\nname = \"bench\"\nhorizon = 300.0\nnx = 100\n[defaults]\nscenarios = [\"paper-nominal\"]\n"
            "ics = [\"stop-and-go\"]\nplants = [\"nonlinear\"]\ncontrollers = [\"backstepping\"]\n"
            f"[[sweep]]\nname = \"tau\"\ntau_factor = {factors}\n")
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "bench.toml"
        p.write_text(text)
        st = load_study(str(p))
        warm = Path(d) / "warm.toml"
        warm.write_text(text.replace(f"tau_factor = {factors}", "tau_factor = [0.9, 1.1]"))
        run_study(load_study(str(warm)), Path(d) / "w0", workers=0, progress=False)
        serial = run_study(st, Path(d) / "serial", workers=0, progress=False)
        from dask.distributed import Client, LocalCluster  # lazy: dask (heavy) only for this bench  # noqa: PLC0415

        t0 = time.perf_counter()
        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=40)
        client = Client(cluster)
        startup = time.perf_counter() - t0
        try:
            t1 = time.perf_counter()
            run_study(load_study(str(warm)), Path(d) / "w2", progress=False, client=client)
            warmup = time.perf_counter() - t1
            par = run_study(st, Path(d) / "par", progress=False, client=client)
        finally:
            client.close()
            cluster.close()
    return {"runs": n_runs, "serial_runs_per_min": serial["runs_per_minute"],
            "dask_2_workers_runs_per_min": par["runs_per_minute"],
            "speedup_2_workers": par["runs_per_minute"] / serial["runs_per_minute"],
            "cluster_startup_s": startup, "worker_warmup_s": warmup,
            "speedup_2_workers_including_startup": serial["wall_s"] / (par["wall_s"] + startup + warmup)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=("all", "sumo"), default="all",
                    help="sumo: only the SUMO closed loop's entries (sumo, sumo_trajectory_sensing)")
    args = ap.parse_args(argv)
    rep = run_bench(args.quick) if args.only == "all" else bench_sumo_only(args.quick)
    print(dumps(rep, indent=None if args.json else 2))
    return 0
