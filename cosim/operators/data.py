"""Closed-loop training data of the NO-control laws: parameter points as PDE scenarios, exact-backstepping
run sequences and state-feedback samples, in a process pool (the loop is cosim.simulate, so this lives
in cosim, not in models/operators)."""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from cosim.scenarios import InitialCondition, Scenario
from cosim.simulate import simulate
from models.control import Backstepping
from models.fd import Greenshields
from models.measurement import Measurement
from models.operators.box import PAPER_BOX
from models.operators.datasets import sample_box


# ---- scenarios of a parameter point ---------------------------------------------------------------
def scenario_for_params(lambda1: float, lambda2: float, tau: float, L: float = 500.0, ic: str = "stop-and-go",
                        amplitude: float | None = None, T: float = 300.0, plant: str = "nonlinear", nx: int = 100,
                        rho_m: float = 0.16, name: str | None = None) -> Scenario:
    """A Greenshields (gamma = 1) scenario with the given characteristic speeds and tau:
    v_f = 2 lambda1 + lambda2, rho* = rho_m (lambda1 + lambda2) / v_f (then v* = lambda1)."""
    v_f = 2.0 * lambda1 + lambda2
    rs = rho_m * (lambda1 + lambda2) / v_f
    return Scenario(name or f"l1={lambda1:.4g},l2={lambda2:.4g},tau={tau:.4g}", Greenshields(v_f, rho_m), rs,
                    tau=tau, L=L, ic=InitialCondition(ic, amplitude), T=T, nx=nx, plant=plant)


def _sequence_run(args):
    (l1, l2, tau), T, t_grid = args
    sc = scenario_for_params(l1, l2, tau, T=T)
    r = simulate(sc, Backstepping(sc.model, "closed-form"))
    u = r.q_cmd - sc.eq.q_star
    return np.interp(t_grid, r.t[:-1], u)


def sequence_data(params: np.ndarray, T: float = 300.0, dt: float = 1.0, workers: int | None = None,
                  progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Exact-backstepping open-loop sequences U(t_k) = q_cmd - q* (veh/s) on t_k = 0, dt, ..., T for each
    parameter row (nonlinear plant, stop-and-go initial condition, nx = 100)."""
    t_grid = np.arange(0.0, T + 0.5 * dt, dt)
    jobs = [(tuple(p), T, t_grid) for p in params]
    return t_grid, np.stack(_pmap(_sequence_run, jobs, workers, progress, "closed loops"))


def _pmap(fn, jobs, workers, progress, desc):
    workers = workers or os.cpu_count() or 1
    bar = None
    if progress:
        from tqdm import tqdm  # lazy: tqdm only with a progress bar; `cosim --help` loads this module  # noqa: PLC0415
        bar = tqdm(total=len(jobs), desc=desc, unit="run")
    out = []
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(workers) as ex:
            for r in ex.map(fn, jobs):
                out.append(r)
                if bar:
                    bar.update()
    else:
        for j in jobs:
            out.append(fn(j))
            if bar:
                bar.update()
    if bar:
        bar.close()
    return out


FEEDBACK_ICS = ("stop-and-go", "stop-and-go-density", "low-frequency", "linear")


def _feedback_run(args):
    from models.operators.control import riemann_fields  # lazy: torch (1.5 s import); `cosim --help` loads this module  # noqa: PLC0415

    (l1, l2, tau), ic, amp, T, n_sensors, every, plant = args
    sc = scenario_for_params(l1, l2, tau, ic=ic, amplitude=amp, T=T, plant=plant)
    ctrl = Backstepping(sc.model, "closed-form")
    r = simulate(sc, ctrl)

    W, Z, U = [], [], []
    for k in range(0, len(r.t) - 1, every):
        rho, v = r.rho[k], r.v[k]
        m = Measurement(float(r.t[k]), r.x, rho, v, rho * v, sc.eq.q_star)
        w, z = riemann_fields(sc.model, m, n_sensors)
        W.append(w)
        Z.append(z)
        U.append(ctrl.command(m.t, m) - sc.eq.q_star)
    return np.array(W), np.array(Z), np.array(U)


def feedback_data(n_runs: int, seed: int, T: float = 200.0, n_sensors: int = 100, every: int = 4,
                  workers: int | None = None, progress: bool = True, box=None):
    """Closed loops of exact backstepping (nonlinear plant, nx = 100) over Sobol parameters of the box and
    random initial conditions (kind from FEEDBACK_ICS, amplitude in [0.02, 0.1]); every `every`-th step
    gives one sample (params, w, z on n_sensors cell centres, U = q_out - q*). Also linear-plant runs for
    one run in four. Returns params (n, 3), W, Z (n, S), U (n,), run index (n,)."""
    box = box or PAPER_BOX
    rng = np.random.default_rng(seed + 104729)
    P = sample_box(box, n_runs, seed, "sobol")
    jobs = [(tuple(p), FEEDBACK_ICS[rng.integers(len(FEEDBACK_ICS))], float(rng.uniform(0.02, 0.1)), T, n_sensors,
             every, "linear" if i % 4 == 3 else "nonlinear") for i, p in enumerate(P)]
    res = _pmap(_feedback_run, jobs, workers, progress, "closed loops")
    params = np.concatenate([np.repeat(P[i:i + 1], len(r[2]), 0) for i, r in enumerate(res)])
    run = np.concatenate([np.full(len(r[2]), i) for i, r in enumerate(res)])
    return params, np.concatenate([r[0] for r in res]), np.concatenate([r[1] for r in res]), \
        np.concatenate([r[2] for r in res]), run
