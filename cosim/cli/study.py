"""`cosim study`: run a study file on Dask and write its report."""

from __future__ import annotations

from pathlib import Path

import cosim.cli.guard as guard
from cosim import costs
from cosim.study.cluster import probe_scheduler
from cosim.sumo.config import SumoPlantConfig
from cosim.study.report import write_report
from cosim.study.robustness import load_study, run_study
from models.jsonio import dumps


def register(sub) -> None:
    p = sub.add_parser("study", help="robustness study: scenario sweeps on a local or distributed Dask cluster")
    p.add_argument("study", help="a study .toml file, or a shipped study name (paper, robustness, sumo-seeds)")
    p.add_argument("--scheduler", default=None, help="address of an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--workers", type=int, default=2, help="local process workers (0: run serially in this process)")
    p.add_argument("--out", default=None, help="results directory (default out/study-<name>)")
    p.add_argument("--resume", action="store_true", help="continue a study: skip every run already in the store")
    p.add_argument("--max-runs", type=int, default=None, help="run at most this many pending runs")
    p.add_argument("--report-only", action="store_true", help="only (re)write the report from the store")
    p.add_argument("--json", action="store_true", help="print one JSON object (no progress bar)")
    p.add_argument("--yes", action="store_true", help="start without asking when the plan (printed first) exceeds "
                   "200 runs or 2 h; without a terminal the study goes on anyway and says so")
    p.set_defaults(func=run)


STUDY_SUMO_T = 1400.0  # a study's SUMO run: about 1400 s of control after the plant's warm-up


def _plan(args, study) -> None:
    """Cap local --workers by the machine and print the plan (guard.plan) of the study's runs."""
    if args.scheduler is None and args.workers > 0:
        args.workers = guard.cap_workers(args.workers, "study")
    if args.scheduler is not None:
        probe_scheduler(args.scheduler)  # before the plan: a wrong address is then the one line
    runs = list(study.runs)[: args.max_runs] if args.max_runs else list(study.runs)
    n_sumo = sum(1 for r in runs if r.get("plant") == "sumo")
    sumo_s, sumo_basis = guard.sumo_run_s(SumoPlantConfig().warmup, STUDY_SUMO_T)
    pde_s, pde_basis = costs.estimate_pde()
    per_run = (n_sumo * sumo_s + (len(runs) - n_sumo) * pde_s) / max(len(runs), 1)
    parts = ([f"{pde_s:.2g} s per PDE run ({pde_basis})"] if n_sumo < len(runs) else []) + \
            ([f"{sumo_s:.0f} s per SUMO run ({sumo_basis})"] if n_sumo else [])
    basis = "; ".join(parts) + "; runs already in --out are skipped with --resume"
    guard.plan("study", len(runs), per_run, 1 if args.scheduler else max(args.workers, 1), args.yes, args.json, basis)


def run(args) -> int:
    study = load_study(args.study)
    out = Path(args.out or f"out/study-{study.name}")
    if args.workers < 0:
        raise ValueError(f"--workers {args.workers}: must be >= 0 (0 runs serially in this process)")
    if args.max_runs is not None and args.max_runs < 1:
        raise ValueError(f"--max-runs {args.max_runs}: must be >= 1 (leave it out to run every pending run)")
    res = {"study": study.name, "n_runs": len(study.runs), "out": str(out)}
    if not args.report_only:
        _plan(args, study)
        res.update(run_study(study, out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                             progress=not args.json, max_runs=args.max_runs))
    rep = write_report(out)
    res.update({"report": rep["report"], "plots": rep["plots"], "failed_total": rep["failed"],
                "thresholds": [{k: v for k, v in t.items() if k != "success_by_value"} for t in rep["thresholds"]]})
    if args.json:
        print(dumps(res))
    else:
        print(f"study {study.name}: {res.get('ran', 0)} runs now, {res.get('skipped_done', 0)} already done, "
              f"{res['failed_total']} failed in total; report: {rep['report']}")
    return 0
