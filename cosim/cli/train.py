"""`cosim train ...`: datasets and training of the neural operators.

    cosim train dataset              kernel datasets (box train/test, paper lambda2 family)
    cosim train no-kernels           DeepONet on kernel data (100 %)
    cosim train pino-kernels         the same with physics loss, half the data
    cosim train pinn-kernels         PINN for the paper nominal parameters + generalization table
    cosim train no-control-paper     lambda2 -> open-loop U(t_k) (paper's NO-control law)
    cosim train no-control-feedback  (parameters, w, z) -> q_out (state feedback)
    cosim train ablation             data-size x physics-loss ablation of the kernel operator
    cosim train ppo-arz              PPO (Stable-Baselines3) on cosim/ARZ-v0: paper and demand presets, the four
                                     initial conditions (learned baseline; default budget 25 min)
    cosim train ppo-sumo             PPO on cosim/SUMO-ramp-v0, default scenario, development seeds 1-20
                                     (default budget 45 min)
    cosim train evaluate             paper-style tables of every shipped operator (paper nominal,
                                     nonlinear and linearized plants; kernel errors; gain cost) and a
                                     markdown report with plots (--report-dir, default out/evaluation)

Every command is seeded (--seed), shows progress bars, writes a versioned checkpoint (constructor
arguments, normalization, training box, metrics; torch.load(weights_only=True)) and a JSON of its
final evaluation, and prints that evaluation. Defaults reproduce the shipped weights in models/weights/;
outputs go to out/train/ (or --out) and replace the shipped files only with --install.
This module parses the options; the library code is in models/operators/ (networks, recipes, training
loops) and cosim/operators/ (closed-loop data, evaluation, the training commands).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from cosim.cli.checks import check_out_dir
from cosim.operators.evaluation import evaluate_operators, format_evaluation, write_evaluation_report
from cosim.operators.training import (DATA_DIR, TRAIN_OUT, _datasets, _kernel_train, _no_control_feedback,
                                      _no_control_paper, ablation, output_path)
from models.jsonio import dumps, write_json
from models.operators.datasets import DATA_MARGIN
from models.operators.recipes import KERNEL_DEFAULTS, PINN_DEFAULTS, PINO_DEFAULTS


TARGETS = ("dataset", "no-kernels", "pino-kernels", "pinn-kernels", "no-control-paper", "no-control-feedback",
           "ablation", "evaluate", "ppo-arz", "ppo-sumo")


def _ppo(args) -> int:
    """`cosim train ppo-arz|ppo-sumo`: train, write the policy (out/train or --install), print the record."""
    from cosim.envs.training import train  # lazy: stable-baselines3 and torch (2 s import); `cosim --help` loads this module  # noqa: PLC0415

    rec = train(args.target, timesteps=args.timesteps, budget_min=args.budget_min, seed=args.seed, out=args.out,
                install=args.install, resume=args.resume, progress=not args.no_progress, threads=args.threads or 1)
    if args.json:
        print(dumps(rec, indent=2))
    else:
        print(f"{rec['name']}: {rec['timesteps']} timesteps, {rec['episodes']} episodes, {rec['wall_s'] / 60:.1f} min"
              f"{' (stopped at the budget)' if rec['stopped_by_budget'] else ''}; "
              f"policy {rec['policy']}, checkpoint {rec['checkpoint']}")
    return 0


def run(args) -> int:
    try:
        return _run_target(args)
    except KeyboardInterrupt as e:  # Ctrl-C, or SIGTERM (cosim.cli.guard): one line, what was kept
        raise type(e)(interrupted_message(args)) from None


CACHES = {"no-control-paper": "no-control-paper.npz", "no-control-feedback": "no-control-feedback.npz"}
SHIPPED = {"no-kernels": "no_kernels.pt", "pino-kernels": "pino_kernels.pt", "pinn-kernels": "pinn_kernels.pt",
           "no-control-paper": "no_control_paper.pt", "no-control-feedback": "no_control_feedback.pt",
           "ablation": "ablation.json", "evaluate": "evaluation.json"}


def interrupted_message(args) -> str:
    """What an interrupted `cosim train` kept (finished datasets, dataset chunks, data caches, the PPO
    checkpoint), where, and how to go on; temporary files of the interrupted write are removed."""
    dd = Path(args.data_dir)
    kept: list[str] = []
    if dd.is_dir():
        for tmp in list(dd.glob("*.tmp.npz")) + list(dd.glob("*.parts/*.tmp.npz")):
            tmp.unlink(missing_ok=True)
        done = sorted(p.stem for p in dd.glob("*.npz") if p.with_suffix(".json").is_file())
        if done and args.target in ("dataset", "no-kernels", "pino-kernels", "pinn-kernels", "ablation"):
            kept.append(f"the finished dataset(s) {', '.join(done)} in {dd}")
        for parts in sorted(dd.glob("*.parts")):
            n = len(list(parts.glob("chunk_*.npz")))
            if n:
                kept.append(f"{n} finished chunk(s) of {parts.name[:-len('.parts')]} in {parts}")
        cache = dd / CACHES.get(args.target, "-")
        if cache.is_file():
            kept.append(f"the closed-loop data {cache}")
    how = "rerun the same command: what was kept is reused"
    if args.target.startswith("ppo-"):
        from cosim.envs.training import POLICY_FILES, TRAIN_OUT as PPO_OUT, output_path as ppo_path  # lazy: stable-baselines3 (loaded already by the training)  # noqa: PLC0415

        path = ppo_path(args.target, args.out, args.install)
        ckpt = path.with_suffix(".ckpt") if args.out else PPO_OUT / Path(POLICY_FILES[args.target]).with_suffix(".ckpt")
        (ckpt / "last.tmp.zip").unlink(missing_ok=True)
        path.with_suffix(".tmp").unlink(missing_ok=True)
        if (ckpt / "last.zip").is_file():
            kept.append(f"the training checkpoint {ckpt / 'last.zip'} (timesteps and wall time in progress.json)")
            how = f"continue with `cosim train {args.target} --resume" + (f" --out {args.out}" if args.out else "") + "`"
        else:
            how = "rerun the same command (no rollout had finished: nothing to resume)"
    elif args.target in SHIPPED and args.target != "dataset":
        out = Path(args.out) if args.out else None
        where = f"--out {out}" if out else "its output"
        tail = (f"; {where} is written only at the end (not changed)" if args.target in ("ablation", "evaluate")
                else f"; the checkpoint ({where}) is written only at the end")
        how += tail
    if not kept:
        return f"interrupted; nothing was kept; {how}"
    return f"interrupted; kept {'; '.join(kept)}; {how}"


def _run_target(args) -> int:
    if args.target.startswith("ppo-"):
        return _ppo(args)
    if args.target == "evaluate":
        from models.operators.training import set_threads  # lazy: torch (1.5 s import); `cosim --help` loads this module  # noqa: PLC0415

        set_threads(args.threads)
        kept: dict = {}
        rep = evaluate_operators(keep=kept)
        txt = format_evaluation(rep)
        print(dumps(rep, indent=2) if args.json else txt)
        out = output_path(args, "evaluation.json")
        out.parent.mkdir(parents=True, exist_ok=True)
        write_json(out, rep, indent=2)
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
    p.add_argument("--resume", action="store_true", help="datasets: keep finished chunks; training: start from --out; ppo-*: continue from the last "
                        "checkpoint (out/train/<policy>.ckpt/last.zip, or beside --out)")
    p.add_argument("--force", action="store_true", help="regenerate datasets even if present")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--json", action="store_true", help="evaluate, ppo-*: print the report as JSON (it is written anyway)")
    p.add_argument("--timesteps", type=int, default=None,
                   help="ppo-*: environment steps to train (default: ppo-arz 1500000, ppo-sumo 15000)")
    p.add_argument("--budget-min", type=float, default=None,
                   help="ppo-*: wall-clock budget in minutes, over resumed runs too (default: ppo-arz 25, ppo-sumo 45); "
                        "training stops at --timesteps or here, whichever comes first")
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
    b = args.budget_min
    if b is not None and not (math.isfinite(b) and 0 < b <= 60):
        refuse("--budget-min", b, "a number of minutes in (0, 60] (the learned baselines' stated cap)")
    for opt, val, lo in (("--timesteps", args.timesteps, 1), ("--threads", args.threads, 1), ("--workers", args.workers, 1), ("--n-runs", args.n_runs, 1),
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
