"""`cosim train ...`: datasets and training of the neural operators (issue 3).

    cosim train dataset              kernel datasets (box train/test, paper lambda2 family)
    cosim train no-kernels           DeepONet on kernel data (100 %)
    cosim train pino-kernels         the same with physics loss, half the data
    cosim train pinn-kernels         PINN for the paper nominal parameters + generalization table
    cosim train no-control-paper     lambda2 -> open-loop U(t_k) (paper's NO-control law)
    cosim train no-control-feedback  (parameters, w, z) -> q_out (state feedback)
    cosim train ablation             data-size x physics-loss ablation of the kernel operator
    cosim train evaluate             paper-style tables of every shipped operator (paper nominal,
                                     nonlinear and linearized plants; kernel errors; gain cost) and a
                                     markdown report with plots (--report-dir, default out/evaluation)

Every command is seeded (--seed), shows progress bars, writes a versioned checkpoint (constructor
arguments, normalization, training box, metrics; torch.load(weights_only=True)) and a JSON of its
final evaluation, and prints that evaluation. Defaults reproduce the shipped weights in models/weights/;
outputs go to out/train/ (or --out) and replace the shipped files only with --install.
Library functions here (closed-loop data) are used by the tests too; torch is imported inside them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from cosim.cli.checks import check_out_dir

from models.fd import Greenshields
from models.operators.datasets import DATA_MARGIN

from cosim.scenarios import InitialCondition, Scenario, get_scenario

ROOT = Path(__file__).resolve().parents[2]  # the repository (cosim/cli/train.py)
DATA_DIR = ROOT / "out" / "datasets"
WEIGHTS_DIR = ROOT / "models" / "weights"
TRAIN_OUT = Path("out") / "train"  # default folder of training outputs (relative to the working directory)


def output_path(args, shipped_name: str) -> Path:
    """Where a training command writes: --out, else the shipped file with --install, else out/train/<name>.
    The shipped files change only with --install."""
    if getattr(args, "install", False):
        if args.out:
            raise ValueError("--install writes the shipped file models/weights/" + shipped_name + "; leave --out out")
        return WEIGHTS_DIR / shipped_name
    return Path(args.out) if args.out else TRAIN_OUT / shipped_name
NOMINAL = (10.0, 20.0, 60.0)
TARGETS = ("dataset", "no-kernels", "pino-kernels", "pinn-kernels", "no-control-paper", "no-control-feedback",
           "ablation", "evaluate")

# Defaults of the shipped models (the training commands reproduce them with these settings).
# NO- and PINO-kernels: two-step (POD) training (models.operators.training.train_kernel_two_step): the
# trunk is fitted to the POD modes of the standardized log-shape data, then the branch to the
# least-squares coefficients and the amplitude head to log max|K|, each by Levenberg-Marquardt
# (float64, full batch). Small tanh nets: trunk 2 -> 24 x 2 -> 2 x 4, branch 3 -> 24 x 2 -> 2 x 4,
# amplitude 3 -> 24 x 2 -> 1. hard_s0: the w basis is (s/L) x the trunk outputs, so S_w(x, 0) = 1 holds
# by construction (the worst point of the box was the error there, at s = 0, x = L of the steepest
# corner); skip: linear paths beside the amplitude and branch nets, fitted by least squares first (the
# nets fit the remainder: log max|K| is close to linear in the log-parameters). Issue 13, measured in
# docs/operators.md ("How the recipe got there").
KERNEL_NET = {"n_basis": 4, "trunk_width": 24, "trunk_depth": 2, "branch_width": 24, "branch_depth": 2,
              "amp_width": 24, "amp_depth": 2, "hard_s0": True, "skip": True}
KERNEL_DEFAULTS = {"method": "two-step", "trunk_steps": 100, "branch_steps": 150, "amp_polish_steps": 150,
                   "trunk_points": 3000, "net": KERNEL_NET}
# The earlier recipe (Adam 16000 steps + L-BFGS rounds, 65 k-parameter nets; 1199 s on 2 threads,
# held-out worst 3.2e-3): `cosim train no-kernels --method adam`.
ADAM_KERNEL_DEFAULTS = {"method": "adam", "adam_steps": 16000, "lbfgs_schedule": (800, 400, 400),
                        "amp_polish_steps": 500}
# PINO: the same two-step fits on half the data, then a joint L-BFGS fine-tune of all weights on the data
# loss + physics_weight x the physics loss (parameters drawn uniformly in the box, not only the data's).
# The fine-tune updates the branch and amplitude nets (the POD-fitted trunk stays fixed), 600 L-BFGS
# iterations; physics on 64 parameter points (half of them on the faces of the box) x 512 collocation
# points, physics_weight 1 (each residual is dimensionless and of order one).
ABLATION_PHYSICS = {"physics_weight": 1.0, "finetune_steps": 600, "physics_params": 64, "physics_points": 512,
                    "physics_face_fraction": 0.5, "finetune_trunk": False}
PINO_DEFAULTS = dict(KERNEL_DEFAULTS, data_fraction=0.5, **ABLATION_PHYSICS)
# The ablation: the shipped two-step recipe at every data fraction, without / with the physics fine-tune.
ABLATION_DEFAULTS = dict(KERNEL_DEFAULTS)
PINN_DEFAULTS = {"adam_steps": 4000, "lbfgs_steps": 500, "physics_weight": 1.0, "batch_params": 1,
                 "batch_points": 1024, "lbfgs_params": 1, "lbfgs_points": 2000, "net": {"width": 48, "depth": 3}}


# Worst-case evaluation (models.operators.accuracy): tensor grid of WORST_CASE_AXIS points per axis
# (geometric spacing, faces and corners included) + the held-out box-test, on the N = 100 triangle and
# at the outlet cell centres of the measurement grids the controllers use: the PDE scenarios (nx = 100)
# and the SUMO segments (25 m cells: 40 on the 1000 m sumo-strong-waves, 80 on the 2000 m sumo-ngsim).
WORST_CASE_AXIS = 9
OUTLET_GRIDS = (40, 80, 100)


# The I-80 calibrations of docs/calibration.md (tau 60 s, L = 500 m): the shipped fit at rho* = 320
# veh/km, its bootstrap bounds, the paper's curve, and lambda2 over the aggregation settings (2.2-3.9 m/s,
# taken with the extreme lambda1 of the bootstrap).
I80_CALIBRATIONS = (((6.88, 4.38, 60.0), "I-80 fit at rho* = 320 veh/km"),
                    ((6.66, 4.79, 60.0), "I-80 bootstrap bound (lambda1 low, lambda2 high)"),
                    ((7.14, 3.17, 60.0), "I-80 bootstrap bound (lambda1 high, lambda2 low)"),
                    ((6.27, 2.2, 60.0), "I-80 aggregation settings, lambda2 low"),
                    ((7.14, 2.2, 60.0), "I-80 aggregation settings, lambda2 low"),
                    ((6.27, 3.9, 60.0), "I-80 aggregation settings, lambda2 high"))
# The range the SUMO re-tune to the I-80 conditions may produce (lambda1 5-9 m/s, lambda2 2-6 m/s, tau
# 20-120 s on the 1000 m segment = 10-60 s at the training length): its corners.
SUMO_RETUNE_CORNERS = tuple(((a, b, c), "SUMO re-tune range, corner") for a in (5.0, 9.0) for b in (2.0, 6.0)
                            for c in (10.0, 60.0))


def design_points(box=None) -> list[dict]:
    """Every design point the project ships or produces, at the kernel operators' training length:
    the PDE presets, every SUMO scenario's design model (cosim/sumo/presets/*_calibration.json, length-scaled) and
    the identified one,
    the I-80 calibrations and the corners of the anticipated SUMO re-tune range. Each row: lambda1,
    lambda2, tau (s, at L = box.L), source, inside (the box)."""
    from models.operator_control import at_training_length  # noqa: PLC0415
    from models.operators.box import KERNEL_BOX  # noqa: PLC0415

    from cosim.scenarios import scenario_names  # noqa: PLC0415

    box = box or KERNEL_BOX
    rows = []
    for n in scenario_names():
        rows.append((at_training_length(get_scenario(n).model, box.L)[0], f"PDE preset {n}"))
    for sumo in sorted((ROOT / "cosim" / "sumo" / "presets").glob("*_calibration.json")):
        m = get_scenario(str(sumo)).model
        name = sumo.name.removesuffix("_calibration.json")
        rows.append((at_training_length(m, box.L)[0], f"SUMO {name} design model (L = {m.L:g} m, tau {m.tau:g} s)"))
    identified = ROOT / "cosim" / "sumo" / "identified_calibration.json"
    if identified.exists():
        m = get_scenario(str(identified)).model
        rows.append((at_training_length(m, box.L)[0], f"SUMO sumo-strong-waves identified model (L = {m.L:g} m, "
                                                      f"tau {m.tau:g} s)"))
    rows += list(I80_CALIBRATIONS) + list(SUMO_RETUNE_CORNERS)
    return [{"lambda1": float(p[0]), "lambda2": float(p[1]), "tau": float(p[2]), "source": src,
             "inside": box.contains(*p)} for p, src in rows]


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
    from models.control import Backstepping  # noqa: PLC0415

    from cosim.simulate import simulate  # noqa: PLC0415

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
        from tqdm import tqdm  # noqa: PLC0415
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
    from models.control import Backstepping  # noqa: PLC0415
    from models.operator_control import riemann_fields  # noqa: PLC0415

    from cosim.simulate import simulate  # noqa: PLC0415

    (l1, l2, tau), ic, amp, T, n_sensors, every, plant = args
    sc = scenario_for_params(l1, l2, tau, ic=ic, amplitude=amp, T=T, plant=plant)
    ctrl = Backstepping(sc.model, "closed-form")
    r = simulate(sc, ctrl)
    from models.measurement import Measurement  # noqa: PLC0415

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
    from models.operators.box import PAPER_BOX  # noqa: PLC0415
    from models.operators.datasets import sample_box  # noqa: PLC0415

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


# ---- commands ---------------------------------------------------------------------------------------
def _datasets(args):
    from models.operators.datasets import load_kernel_dataset, standard_datasets  # noqa: PLC0415

    from models.operators.box import KERNEL_BOX  # noqa: PLC0415
    from models.operators.datasets import BOUNDARY_PER_EDGE, BOUNDARY_PER_FACE  # noqa: PLC0415

    d = Path(args.data_dir)
    names = ("box-train", "box-test", "paper-lambda2-train", "paper-lambda2-test")
    if all((d / f"{n}.npz").exists() for n in names) and not getattr(args, "force", False):
        ds = {n: load_kernel_dataset(d / n) for n in names}
        tr = ds["box-train"].meta
        if (tr.get("box") == KERNEL_BOX.to_dict() and tr.get("n_per_face") == BOUNDARY_PER_FACE
                and tr.get("n_per_edge") == BOUNDARY_PER_EDGE and tr.get("margin") == args.data_margin):
            return ds
        print(f"the datasets in {d} are of another box or sampling: regenerating them")
    return standard_datasets(d, seed=0, workers=args.workers, progress=not args.no_progress, margin=args.data_margin)


def _print_metrics(title: str, m: dict) -> None:
    print(f"\n{title}")
    for k, v in m.items():
        if isinstance(v, float):
            print(f"  {k:28s} {v:.4e}")
        elif not isinstance(v, (dict, list)):
            print(f"  {k:28s} {v}")


def _kernel_train(args, defaults: dict, name: str, pinn: bool = False) -> dict:
    import torch  # noqa: PLC0415

    from models.operators.accuracy import worst_case  # noqa: PLC0415
    from models.operators.box import KERNEL_BOX, PAPER_BOX  # noqa: PLC0415
    from models.operators.checkpoint import load_checkpoint, save_checkpoint  # noqa: PLC0415
    from models.operators.datasets import KernelDataset, kernel_sample  # noqa: PLC0415
    from models.operators.training import (KernelTrainConfig, evaluate_kernel_operator,  # noqa: PLC0415
                                           set_threads, train_kernel_operator, train_kernel_two_step)

    set_threads(args.threads)
    ds = _datasets(args)
    kw = dict(defaults)
    if getattr(args, "method", None) == "adam" and kw.get("method") == "two-step":
        kw = dict(ADAM_KERNEL_DEFAULTS, **{k: v for k, v in kw.items() if k in ("data_fraction", "physics_weight")})
    for k in ("adam_steps", "lbfgs_steps", "lbfgs_rounds", "physics_weight", "data_fraction", "finetune_steps"):
        v = getattr(args, k, None)
        if v is not None:
            kw[k] = v
            if k in ("lbfgs_steps", "lbfgs_rounds"):
                kw.pop("lbfgs_schedule", None)
    cfg = KernelTrainConfig(seed=args.seed, **kw)
    out = output_path(args, f"{name.replace('-', '_')}.pt")
    init = None
    if args.resume and out.exists():
        init, _ = load_checkpoint(out)
        init.train()
        print(f"resuming from the weights in {out} (optimizer state restarted)")
    if pinn:
        Kw, Kv, _ = kernel_sample(*NOMINAL, 500.0, 100)
        train = KernelDataset(np.array([NOMINAL]), Kw[None], Kv[None], 500.0, 100, {"name": "paper-nominal"})
        net, hist = train_kernel_operator(train, cfg, PAPER_BOX, net=init, progress=not args.no_progress,
                                          pinn_params=np.array(NOMINAL))
    else:
        fit = train_kernel_two_step if cfg.method == "two-step" else train_kernel_operator
        net, hist = fit(ds["box-train"], cfg, KERNEL_BOX, net=init, progress=not args.no_progress)
    metrics = {"held_out_box": evaluate_kernel_operator(net, ds["box-test"]),
               "held_out_paper_lambda2": evaluate_kernel_operator(net, ds["paper-lambda2-test"])}
    Kw, Kv, _ = kernel_sample(*NOMINAL, 500.0, 100)
    nominal = KernelDataset(np.array([NOMINAL]), Kw[None], Kv[None], 500.0, 100, {"name": "paper-nominal"})
    metrics["paper_nominal"] = evaluate_kernel_operator(net, nominal)
    error_map = None
    if pinn:
        metrics["generalization"] = pinn_generalization(net)
    else:
        metrics["worst_case"], error_map = worst_case(net, KERNEL_BOX, WORST_CASE_AXIS, Ns=(100,),
                                                      outlet_nx=OUTLET_GRIDS, held_out=ds["box-test"])
    n_tr = ds["box-train"].n
    train_info = dict(cfg.to_dict(), history={k: v for k, v in hist.items()}, torch=torch.__version__,
                      dataset=(f"box-train ({n_tr} samples: log-Sobol seed 0 + faces and edges, N = 100)"
                               if not pinn else "paper nominal"))
    save_checkpoint(out, net, box=(PAPER_BOX if pinn else KERNEL_BOX).to_dict(), train=train_info, metrics=metrics,
                    meta={"name": name, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
                    error_map=error_map)
    for k, m in metrics.items():
        if isinstance(m, dict) and "max_rel_err" in m:
            _print_metrics(f"{name}: {k}", m)
    if "worst_case" in metrics:
        print("\n" + format_worst_case({name: metrics["worst_case"]}))
    if pinn:
        print("\nPINN generalization (max abs error / max|K| of the exact kernel):")
        for row in metrics["generalization"]:
            print(f"  lambda1={row['lambda1']:7.3f} lambda2={row['lambda2']:7.3f} tau={row['tau']:6.1f}  "
                  f"max_rel_err={row['max_rel_err']:.3e}")
    print(f"\nwrote {out} and {out.with_suffix('.json')}")
    return metrics


def pinn_generalization(net, lambda2_values=(5.0, 10.0, 15.0, 18.0, 20.0, 22.0, 25.0)) -> list[dict]:
    """Errors of a (nominal) kernel network at other parameter values: lambda2 along the paper's family
    (lambda1 = (40 - lambda2)/2, tau = 60) and the demand / NGSIM presets."""
    from models.operators.datasets import KernelDataset, kernel_sample, paper_lambda1  # noqa: PLC0415
    from models.operators.training import evaluate_kernel_operator  # noqa: PLC0415

    pts = [(float(paper_lambda1(l2)), l2, 60.0, "paper family") for l2 in lambda2_values]
    for nm in ("demand-high", "demand-low", "ngsim-calibrated"):
        m = get_scenario(nm).model
        pts.append((m.lambda1, m.lambda2, m.tau, nm))
    rows = []
    for l1, l2, tau, label in pts:
        Kw, Kv, _ = kernel_sample(l1, l2, tau, 500.0, 100)
        e = evaluate_kernel_operator(net, KernelDataset(np.array([[l1, l2, tau]]), Kw[None], Kv[None], 500.0, 100, {}))
        rows.append({"lambda1": l1, "lambda2": l2, "tau": tau, "case": label, "max_rel_err": e["max_rel_err"],
                     "max_abs_err": e["max_abs_err"], "mean_abs_err": e["mean_abs_err"]})
    return rows


def _no_control_paper(args) -> dict:
    import torch  # noqa: PLC0415

    from models.operators.checkpoint import save_checkpoint  # noqa: PLC0415
    from models.operators.control_training import ControlTrainConfig, train_sequence_operator  # noqa: PLC0415
    from models.operators.datasets import sample_paper_lambda2  # noqa: PLC0415
    from models.operators.training import set_threads  # noqa: PLC0415

    set_threads(args.threads)
    T = 300.0
    cache = Path(args.data_dir) / "no-control-paper.npz"
    if cache.exists():
        with np.load(cache) as a:
            Ptr, Pte, t, Utr, Ute = a["Ptr"], a["Pte"], a["t"], a["Utr"], a["Ute"]
    else:
        Ptr = sample_paper_lambda2(args.n_runs, args.seed, method="uniform-grid")
        Pte = sample_paper_lambda2(max(args.n_runs // 4, 4), args.seed + 1, method="lhs")
        t, Utr = sequence_data(Ptr, T, workers=args.workers, progress=not args.no_progress)
        _, Ute = sequence_data(Pte, T, workers=args.workers, progress=not args.no_progress)
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, Ptr=Ptr, Pte=Pte, t=t, Utr=Utr, Ute=Ute)
    cfg = ControlTrainConfig(seed=args.seed, adam_steps=args.adam_steps or 4000, lbfgs_steps=args.lbfgs_steps or 300,
                             batch=32)
    net, hist = train_sequence_operator(Ptr[:, 1], t, Utr, cfg, progress=not args.no_progress)
    with torch.no_grad():
        pred = net(torch.as_tensor(Pte[:, 1]), torch.as_tensor(t)).numpy()
    err = np.abs(pred - Ute)
    scale = np.abs(Ute).max(1)
    metrics = {"held_out_lambda2": {"n": int(len(Pte)), "max_abs_err_veh_s": float(err.max()),
                                    "mean_abs_err_veh_s": float(err.mean()),
                                    "max_rel_err": float((err.max(1) / scale).max()),
                                    "mean_rel_err": float((err.mean(1) / scale).mean())}}
    out = output_path(args, "no_control_paper.pt")
    fam = {"lambda2": [3.0, 25.0], "v_f": 40.0, "tau": 60.0, "L": 500.0, "T": T, "n_t": int(len(t)),
           "ic": "stop-and-go", "plant": "nonlinear", "nx": 100}
    from models.operators.box import ParameterBox  # noqa: PLC0415

    box = ParameterBox((7.5, 18.5), (3.0, 25.0), (60.0, 60.0), 500.0)
    save_checkpoint(out, net, box=box.to_dict(), train=dict(cfg.to_dict(), history=hist, n_runs=int(len(Ptr))),
                    metrics=metrics, meta={"name": "no-control-paper", "family": fam})
    _print_metrics("no-control-paper: held-out lambda2", metrics["held_out_lambda2"])
    print(f"\nwrote {out}")
    return metrics


def _no_control_feedback(args) -> dict:
    import torch  # noqa: PLC0415

    from models.operators.box import PAPER_BOX  # noqa: PLC0415
    from models.operators.checkpoint import save_checkpoint  # noqa: PLC0415
    from models.operators.control_training import ControlTrainConfig, train_feedback_operator  # noqa: PLC0415
    from models.operators.training import set_threads  # noqa: PLC0415

    set_threads(args.threads)
    cache = Path(args.data_dir) / "no-control-feedback.npz"
    if cache.exists():
        with np.load(cache) as a:
            tr = tuple(a[k] for k in ("P", "W", "Z", "U", "run"))
            te = tuple(a[k + "_te"] for k in ("P", "W", "Z", "U", "run"))
    else:
        tr = feedback_data(args.n_runs, args.seed, workers=args.workers, progress=not args.no_progress)
        te = feedback_data(max(args.n_runs // 4, 4), args.seed + 1, workers=args.workers,
                           progress=not args.no_progress)
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, **dict(zip(("P", "W", "Z", "U", "run"), tr)),
                 **{k + "_te": v for k, v in zip(("P", "W", "Z", "U", "run"), te)})
    cfg = ControlTrainConfig(seed=args.seed, adam_steps=args.adam_steps or 4000, lbfgs_steps=args.lbfgs_steps or 300,
                             batch=512)
    net, hist = train_feedback_operator(*tr[:4], cfg, progress=not args.no_progress)
    with torch.no_grad():
        pred = net(*(torch.as_tensor(a) for a in te[:3])).numpy()
    err = np.abs(pred - te[3])
    metrics = {"held_out_runs": {"n_samples": int(len(err)), "n_runs": int(te[4].max() + 1),
                                 "max_abs_err_veh_s": float(err.max()), "mean_abs_err_veh_s": float(err.mean()),
                                 "rel_rms_err": float(np.sqrt((err ** 2).mean() / (te[3] ** 2).mean()))}}
    out = output_path(args, "no_control_feedback.pt")
    save_checkpoint(out, net, box=PAPER_BOX.to_dict(),
                    train=dict(cfg.to_dict(), history=hist, n_runs=int(tr[4].max() + 1), n_samples=int(len(tr[3]))),
                    metrics=metrics, meta={"name": "no-control-feedback", "sensors": "cell centres (i+1/2) L/n"})
    _print_metrics("no-control-feedback: held-out closed-loop samples", metrics["held_out_runs"])
    print(f"\nwrote {out}")
    return metrics


def ablation(args) -> list[dict]:
    """Data fraction x physics loss, each run with the same reduced budget; table to JSON and stdout."""
    from models.operators.box import KERNEL_BOX  # noqa: PLC0415
    from models.operators.training import (KernelTrainConfig, evaluate_kernel_operator,  # noqa: PLC0415
                                           set_threads, train_kernel_two_step)

    set_threads(args.threads)
    ds = _datasets(args)
    rows = []
    for frac in args.fractions:
        for pw in (0.0, 1.0):
            kw = dict(ABLATION_DEFAULTS, data_fraction=frac, **(ABLATION_PHYSICS if pw > 0 else {}))
            cfg = KernelTrainConfig(seed=args.seed, **kw)
            net, hist = train_kernel_two_step(ds["box-train"], cfg, KERNEL_BOX, progress=not args.no_progress)
            m = evaluate_kernel_operator(net, ds["box-test"])
            rows.append({"data_fraction": frac, "n_data": hist["n_data"], "physics_weight": pw,
                         "max_rel_err": m["max_rel_err"], "median_rel_err": m["median_rel_err"],
                         "p95_rel_err": m["p95_rel_err"], "mean_abs_err": m["mean_abs_err"],
                         "train_time_s": hist["train_time_s"]})
            print(f"fraction {frac:5.2f} (n={hist['n_data']:4d}) physics {pw:.1f}: max_rel {m['max_rel_err']:.3e} "
                  f"median_rel {m['median_rel_err']:.3e} ({hist['train_time_s']:.0f} s)", flush=True)
    out = output_path(args, "ablation.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"recipe": {"no_physics": ABLATION_DEFAULTS, "physics": ABLATION_PHYSICS},
                               "seed": args.seed, "threads": args.threads, "rows": rows}, indent=2))
    print(f"wrote {out}")
    return rows


def gain_costs(model, operators: dict, N: int = 100, repeat: int = 20) -> dict:
    """Seconds to obtain the gains for a new parameter value: numerical kernel solve (N grid, whole
    triangle), closed form (whole triangle), and each kernel operator's inference at the N + 1 outlet
    points (what the controller uses) and on the whole triangle; best of `repeat`."""
    from models.kernels import closed_form, numerical_kernels  # noqa: PLC0415
    from models.operator_control import model_params  # noqa: PLC0415

    def best(f, n=repeat):
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        return min(ts)

    out = {"numerical_solve_s": best(lambda: numerical_kernels(model, N)),
           "closed_form_s": best(lambda: closed_form(model, N))}
    s = np.linspace(0.0, model.L, N + 1)
    for name, op in operators.items():
        # DeepONets cache their trunk basis per point set: the first call on a new grid also evaluates
        # the trunk (timed apart, cache cleared); the repeats are the cost for a new parameter value
        if hasattr(op.net, "clear_basis_cache"):
            op.net.clear_basis_cache()
            t0 = time.perf_counter()
            op.for_model(model, N)
            out[f"{name}_triangle_first_call_on_grid_s"] = time.perf_counter() - t0
        out[f"{name}_outlet_inference_s"] = best(lambda op=op: op.outlet(*model_params(model), s, L=model.L))
        out[f"{name}_triangle_inference_s"] = best(lambda op=op: op.for_model(model, N), max(3, repeat // 4))
    return out



def worst_case_report(ops: dict) -> tuple[dict, dict, list]:
    """Worst case of each box-trained kernel operator (not the PINN) over its box: the tensor grid
    (WORST_CASE_AXIS per axis) + the held-out Latin hypercube (box-test: seed 1, 200 points, solved
    here), N = 100 triangle and the outlet grids OUTLET_GRIDS; and the error of each design point."""
    from models.operators.accuracy import point_errors, worst_case  # noqa: PLC0415
    from models.operators.datasets import KernelDataset, kernel_sample, sample_box  # noqa: PLC0415

    wc, maps, dp = {}, {}, design_points()
    held = {}
    for n, op in ops.items():
        if op.kind != "kernel-deeponet":
            continue
        box = op.box
        key = (tuple(box.lo), tuple(box.hi), box.L)
        if key not in held:
            P = sample_box(box, 200, 1, "lhs")
            ks = [kernel_sample(*p, box.L, 100) for p in P]
            held[key] = KernelDataset(P, np.stack([k[0] for k in ks]), np.stack([k[1] for k in ks]), box.L, 100,
                                      {"name": "box-test"})
        wc[n], maps[n] = worst_case(op.net, box, WORST_CASE_AXIS, Ns=(100,), outlet_nx=OUTLET_GRIDS,
                                    held_out=held[key])
        inside = [r for r in dp if box.contains(r["lambda1"], r["lambda2"], r["tau"])]
        e = point_errors(op.net, np.array([[r["lambda1"], r["lambda2"], r["tau"]] for r in inside]), box.L,
                         (100,), OUTLET_GRIDS)["max"] if inside else []
        it = iter(e)
        for r in dp:
            r[n] = float(next(it)) if box.contains(r["lambda1"], r["lambda2"], r["tau"]) else None
    return wc, maps, dp


def format_worst_case(wc: dict, dp: list | None = None) -> str:
    L = ["Worst case over the whole box (tensor grid + held-out Latin hypercube; N = 100 triangle and the "
         f"outlet cell centres of nx = {', '.join(map(str, OUTLET_GRIDS))}), max abs error / max|K|:",
         f"{'operator':14s} {'n':>5s} {'max':>10s} {'p95':>10s} {'median':>10s}  argmax (lambda1, lambda2, tau)"]
    for n, w in wc.items():
        a = w["argmax"]
        L.append(f"{n:14s} {w['n']:5d} {w['max']:10.3e} {w['p95']:10.3e} {w['median']:10.3e}  "
                 f"({a['lambda1']:.4g}, {a['lambda2']:.4g}, {a['tau']:.4g})")
        for k, v in w.get("per_set", {}).items():
            L.append(f"  {k:30s} n {v['n']:4d}  max {v['max']:.3e}  p95 {v['p95']:.3e}  median {v['median']:.3e}")
    if dp:
        names = [n for n in wc]
        L.append("\nDesign points (at L = 500 m), max abs error / max|K|:")
        L.append(f"{'lambda1':>8s} {'lambda2':>8s} {'tau':>6s} " + " ".join(f"{n:>13s}" for n in names) + "  source")
        for r in dp:
            vals = " ".join(f"{r[n]:13.3e}" if r.get(n) is not None else f"{'outside':>13s}" for n in names)
            L.append(f"{r['lambda1']:8.3f} {r['lambda2']:8.3f} {r['tau']:6.1f} {vals}  {r['source']}")
    return "\n".join(L)


def evaluate_operators(T: float = 300.0, plants=("nonlinear", "linear"), names=None, N: int = 100,
                       keep: dict | None = None) -> dict:
    """Paper-style tables on the paper nominal scenario: closed-loop errors against exact backstepping,
    traffic indices in % of backstepping, per-step cost; kernel errors; gain acquisition cost.
    keep: if given, filled with the kernels ("kernels": name -> Kernels, "exact") and the closed-loop
    results ("results": plant -> [Result, ...], the reference first) for the plots."""
    from models.kernels import kernel_errors, numerical_kernels  # noqa: PLC0415
    from models.operator_control import KernelOperator  # noqa: PLC0415

    from cosim import metrics  # noqa: PLC0415
    from cosim.controllers import make_controller  # noqa: PLC0415
    from cosim.operators_registry import OPERATOR_CONTROLLERS  # noqa: PLC0415
    from cosim.simulate import simulate  # noqa: PLC0415

    names = list(names or OPERATOR_CONTROLLERS)
    rep = {"scenario": "paper-nominal", "T_s": T, "closed_loop": {}, "kernels": {}, "gain_cost": {}}
    base = get_scenario("paper-nominal", T=T)
    exact = numerical_kernels(base.model, N)
    ops = {n: KernelOperator.load(n) for n in names if n.endswith("-kernels")}
    kept = {"exact": exact, "kernels": {}, "results": {}}
    for n, op in ops.items():
        kept["kernels"][n] = op.for_model(base.model, N)
        rep["kernels"][n] = kernel_errors(kept["kernels"][n], exact)
    rep["worst_case"], kept["error_maps"], rep["design_points"] = worst_case_report(ops)
    rep["gain_cost"] = gain_costs(base.model, ops, N)
    for plant in plants:
        sc = base.with_(plant=plant)
        ref = simulate(sc, make_controller("backstepping", sc))
        rows = []
        kept["results"][plant] = [ref]
        for n in names:
            r = simulate(sc, make_controller(n, sc))
            kept["results"][plant].append(r)
            rows.append({"controller": n, **metrics.errors_vs(r, ref), **metrics.indices_percent(r, ref),
                         "per_step_us": r.timings["per_step_controller_s"] * 1e6,
                         "rel_norm_final": float(r.rel_norm[-1]), "convergence_time_s": metrics.convergence_time(r)})
        rows.append({"controller": "backstepping (reference)", **metrics.errors_vs(ref, ref),
                     **metrics.indices_percent(ref, ref), "per_step_us": ref.timings["per_step_controller_s"] * 1e6,
                     "rel_norm_final": float(ref.rel_norm[-1]), "convergence_time_s": metrics.convergence_time(ref)})
        rep["closed_loop"][plant] = rows
    if keep is not None:
        keep.update(kept)
    return rep


def write_evaluation_report(rep: dict, kept: dict, out: Path, text: str | None = None) -> Path:
    """out/report.md: the evaluation tables (text: ``format_evaluation(rep)`` if not given) and plots of
    the kernels, the kernel errors against the numerical solver, the closed-loop density fields, q_out(t)
    and the relative norms."""
    from cosim import plots  # noqa: PLC0415

    out.mkdir(parents=True, exist_ok=True)
    exact = kept["exact"]
    figs = [plots.kernels_plot(exact.Kw, exact.Kv, exact.L, out / "kernels_exact.png",
                               "exact kernels (numerical solver), paper nominal")]
    for n, k in kept["kernels"].items():
        figs.append(plots.kernels_plot(k.Kw, k.Kv, k.L, out / f"kernels_{n}.png", f"{n}, paper nominal"))
    if kept["kernels"]:
        figs.append(plots.kernel_errors_plot(exact, kept["kernels"], out / "kernel_errors.png"))
    if kept.get("error_maps"):
        figs.append(plots.error_map_slices(kept["error_maps"], out / "worst_case_error_slices.png"))
    for plant, results in kept["results"].items():
        figs.append(plots.comparison_fields(results, out / f"closed_loop_{plant}_fields.png"))
        figs.append(plots.comparison(results, out / f"closed_loop_{plant}_outflow_norm.png"))
    text = format_evaluation(rep) if text is None else text
    body = ["# Operator evaluation (paper nominal)", "", "Made by `cosim train evaluate`.", "", "```", text, "```", ""]
    body += [f"![{f.stem}]({f.name})" for f in figs]
    path = out / "report.md"
    path.write_text("\n".join(body) + "\n")
    return path


def format_evaluation(rep: dict) -> str:
    L = []
    if rep.get("worst_case"):
        L += [format_worst_case(rep["worst_case"], rep.get("design_points")), ""]
    L += [f"Kernel errors on the paper nominal case (N = 100 grid), against the numerical solver:",
         f"{'operator':16s} {'max abs':>10s} {'mean abs':>10s} {'max/max|K|':>11s} {'mean/max|K|':>11s}"]
    for n, e in rep["kernels"].items():
        L.append(f"{n:16s} {e['max_abs_err']:10.3e} {e['mean_abs_err']:10.3e} {e['max_rel_err']:11.3e} "
                 f"{e['mean_rel_err']:11.3e}")
    g = rep["gain_cost"]
    L.append("\nCost to obtain the gains for a new parameter value (best of 20, this CPU):")
    for k, v in g.items():
        L.append(f"  {k:32s} {v * 1e3:9.3f} ms   ({v / g['numerical_solve_s']:.3g} x numerical solve)")
    for plant, rows in rep["closed_loop"].items():
        L.append(f"\nClosed loop, paper nominal, {plant} plant, T = {rep['T_s']:g} s, errors against exact backstepping "
                 "(rho veh/km, v km/h):")
        L.append(f"{'controller':26s} {'MSE_rho %':>10s} {'MSE_v %':>10s} {'max|drho|':>9s} {'mean|drho|':>10s} "
                 f"{'max|dv|':>8s} {'mean|dv|':>8s} {'fuel %':>7s} {'comf %':>7s} {'TTT %':>7s} {'us/step':>8s}")
        for r in rows:
            L.append(f"{r['controller']:26s} {100 * r['mse_rho']:10.3e} {100 * r['mse_v']:10.3e} "
                     f"{r['max_abs_rho_veh_km']:9.3g} {r['mean_abs_rho_veh_km']:10.3g} {r['max_abs_v_km_h']:8.3g} "
                     f"{r['mean_abs_v_km_h']:8.3g} {r['fuel_pct']:7.2f} {r['comfort_pct']:7.2f} {r['ttt_pct']:7.2f} "
                     f"{r['per_step_us']:8.2f}")
    return "\n".join(L)


def run(args) -> int:
    if args.target == "evaluate":
        from models.operators.training import set_threads  # noqa: PLC0415

        set_threads(args.threads)
        kept: dict = {}
        rep = evaluate_operators(keep=kept)
        txt = format_evaluation(rep)
        print(json.dumps(rep, indent=2, default=lambda o: None if o is None else float(o)) if args.json else txt)
        out = output_path(args, "evaluation.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(rep, indent=2, default=lambda o: None if o is None else float(o)))
        out.with_suffix(".md").write_text("```\n" + txt + "\n```\n")
        report = write_evaluation_report(rep, kept, Path(args.report_dir), txt)
        if not args.json:
            print(f"wrote {out}, {out.with_suffix('.md')} and the report with plots {report}")
        return 0
    if args.target == "dataset":
        ds = _datasets(args)
        for n, d in ds.items():
            print(f"{n:22s} n = {d.n:5d}  N = {d.N}  closed-form check max rel err {d.meta['closed_form_max_rel_err']:.2e}")
        return 0
    if args.target == "no-kernels":
        _kernel_train(args, KERNEL_DEFAULTS, "no-kernels")
    elif args.target == "pino-kernels":
        _kernel_train(args, PINO_DEFAULTS, "pino-kernels")
    elif args.target == "pinn-kernels":
        _kernel_train(args, PINN_DEFAULTS, "pinn-kernels", pinn=True)
    elif args.target == "no-control-paper":
        _no_control_paper(args)
    elif args.target == "no-control-feedback":
        _no_control_feedback(args)
    elif args.target == "ablation":
        ablation(args)
    return 0


def register(subparsers) -> argparse.ArgumentParser:
    """Add the `train` subcommand to a cosim argparse subparsers object."""
    p = subparsers.add_parser("train", help="build datasets and train the neural operators",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("target", choices=TARGETS, help="what to build or train: " + ", ".join(TARGETS))
    p.add_argument("--seed", type=int, default=0, help="seed of the data sampling and the network initialization (default 0)")
    p.add_argument("--data-dir", default=str(DATA_DIR), help="dataset folder (default out/datasets)")
    p.add_argument("--out", default=None,
                   help=f"output file (checkpoint .pt, or the .json of evaluate/ablation); default "
                        f"{TRAIN_OUT}/<name>, or the shipped file in models/weights with --install")
    p.add_argument("--install", action="store_true",
                   help="write to the shipped file in models/weights (replacing what the project ships) "
                        "instead of out/train; refused together with --out")
    p.add_argument("--report-dir", default="out/evaluation",
                   help="evaluate: folder of the markdown report with plots (default out/evaluation)")
    p.add_argument("--adam-steps", type=int, default=None, help="adam recipe: Adam steps (default: the recipe's)")
    p.add_argument("--lbfgs-steps", type=int, default=None, help="adam recipe: L-BFGS iterations (default: the recipe's)")
    p.add_argument("--lbfgs-rounds", type=int, default=None, help="L-BFGS rounds, each on a fresh random batch")
    p.add_argument("--method", choices=("two-step", "adam"), default=None,
                   help="no-/pino-kernels: two-step POD fits (default) or the earlier Adam + L-BFGS recipe")
    p.add_argument("--finetune-steps", type=int, default=None, help="two-step: joint L-BFGS fine-tune iterations")
    p.add_argument("--physics-weight", type=float, default=None,
                   help="pino-kernels: weight of the physics loss against the data loss (default: the recipe's, 1)")
    p.add_argument("--data-fraction", type=float, default=None,
                   help="share of the training set used, in (0, 1] (default: 1; pino-kernels 0.5)")
    p.add_argument("--fractions", type=float, nargs="+", default=[1.0, 0.5, 0.1, 0.02], help="ablation fractions")
    p.add_argument("--n-runs", type=int, default=None, help="closed-loop runs for the control-law data")
    p.add_argument("--workers", type=int, default=None, help="process workers of the dataset builders (default: CPU count)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: CPU count, at most 4)")
    p.add_argument("--resume", action="store_true", help="datasets: keep finished chunks; training: start from --out")
    p.add_argument("--force", action="store_true", help="regenerate datasets even if present")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="evaluate: print the report as JSON (it is written anyway)")
    p.add_argument("--data-margin", type=float, default=DATA_MARGIN,
                   help=f"dataset: box-train samples the kernel box widened by this factor on a log scale "
                        f"(>= 1, default {DATA_MARGIN})")
    p.set_defaults(func=_run_defaults)
    return p


def check_train_options(args) -> None:
    """Refuse impossible options before any dataset or training work: one line naming the option."""
    def refuse(opt, val, allowed):
        raise ValueError(f"{opt} {val:g}: must be {allowed}" if isinstance(val, float) else f"{opt} {val}: must be {allowed}")

    if args.install and args.out:
        raise ValueError("--install writes the shipped files in models/weights; leave --out out")
    if not (math.isfinite(args.data_margin) and 1.0 <= args.data_margin <= 2.0):
        refuse("--data-margin", args.data_margin, "in [1, 2] (a factor on a log scale)")
    if args.seed < 0:
        refuse("--seed", args.seed, "an integer >= 0")
    for opt, val, lo in (("--threads", args.threads, 1), ("--workers", args.workers, 1), ("--n-runs", args.n_runs, 1),
                         ("--lbfgs-rounds", args.lbfgs_rounds, 1), ("--adam-steps", args.adam_steps, 0),
                         ("--lbfgs-steps", args.lbfgs_steps, 0), ("--finetune-steps", args.finetune_steps, 0)):
        if val is not None and val < lo:
            refuse(opt, val, f"a whole number >= {lo}")
    f = args.data_fraction
    if f is not None and not (math.isfinite(f) and 0.0 < f <= 1.0):
        refuse("--data-fraction", f, "in (0, 1] (the share of the training set)")
    w = args.physics_weight
    if w is not None and not (math.isfinite(w) and w >= 0.0):
        refuse("--physics-weight", w, "a finite number >= 0")
    for f in args.fractions:
        if not (math.isfinite(f) and 0.0 < f <= 1.0):
            refuse("--fractions", f, "shares in (0, 1]")
    dd = Path(args.data_dir)
    if dd.exists() and not dd.is_dir():
        raise ValueError(f"--data-dir {args.data_dir}: exists and is not a directory")
    if args.target == "evaluate":
        check_out_dir(args.report_dir, "--report-dir")
    if args.out:
        out = Path(args.out)
        if out.is_dir():
            raise ValueError(f"--out {args.out}: is a directory; give the checkpoint's file name (e.g. {out / 'weights.pt'})")
        try:
            check_out_dir(str(out.parent or "."), "--out")
        except ValueError as e:
            raise ValueError(f"--out {args.out}: its folder cannot be written ({str(e).split(': ', 1)[-1]})") from None


def _run_defaults(args) -> int:
    check_train_options(args)
    if args.n_runs is None:
        args.n_runs = {"no-control-paper": 96, "no-control-feedback": 96}.get(args.target, 0)
    return run(args)


def main(argv=None) -> int:  # for `python -m cosim.cli.train`
    ap = argparse.ArgumentParser(prog="cosim")
    sub = ap.add_subparsers(dest="cmd", required=True)
    register(sub)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
