"""The driver calibration job: pairs from a trajectory table, a fit per pair and model, the population
and the hold-out check, written as it goes so that a rerun resumes (``cosim sumo-drivers``).

Files under ``out``: ``fits-MODEL.jsonl`` (one line per fitted pair, appended as each finishes, with
the setup's and the data's digests; a rerun keeps the lines whose digests match and fits the rest) and
``drivers.json`` (the report, rewritten when a model is done). For IDM the report also holds the
drivers' headway noise fitted on the same pairs (``calibration.cf_noise.fit_noise``).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import statistics
import sys
from dataclasses import replace
from pathlib import Path
from typing import Callable

from models.jsonio import dumps, write_json

from .cf_fit import DEFAULT_SETUPS, OBJECTIVES, FitSetup, cross_validate, fit_pair, population
from .cf_hier import hierarchical_population
from .cf_noise_fit import fit_noise
from .cf_pairs import Pair, extract_pairs

__all__ = ["calibrate_drivers", "pair_key", "DRIVERS_FORMAT"]

DRIVERS_FORMAT = 1
POPULATION_FITS = ("independent", "hierarchical")


def pair_key(p: Pair) -> str:
    return f"{p.follower}-{p.leader}-{p.t.size}"


def _data_digest(pairs: tuple[Pair, ...]) -> str:
    h = hashlib.sha256()
    for p in pairs:
        h.update(pair_key(p).encode())
        h.update(p.x_follower.tobytes())
        h.update(p.x_leader.tobytes())
    return h.hexdigest()[:16]


def _kept_fits(path: Path, setup_digest: str, data_digest: str) -> dict[str, dict]:
    """The fitted pairs of an earlier run with the same setup and data (a torn last line is ignored)."""
    kept: dict[str, dict] = {}
    if not path.exists():
        return kept
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if rec.get("setup") == setup_digest and rec.get("data") == data_digest:
            kept[rec["key"]] = rec["fit"]
    return kept


def _fit_all(setup: FitSetup, pairs: tuple[Pair, ...], seed: int, log: Path | None,
             progress: Callable[[str], None]) -> list[dict]:
    sd, dd = setup.digest(), _data_digest(pairs)
    done = _kept_fits(log, sd, dd) if log else {}
    if done:
        progress(f"{setup.model}: {len(done)} of {len(pairs)} pairs kept from {log}")
    fits = []
    for i, p in enumerate(pairs):
        key = pair_key(p)
        if key not in done:
            done[key] = fit_pair(setup, p, seed=seed + i)
            if log:
                with log.open("a") as fh:
                    fh.write(dumps({"setup": sd, "data": dd, "key": key, "fit": done[key]}) + "\n")
                    fh.flush()
                    os.fsync(fh.fileno())
            f = done[key]
            progress(f"{setup.model}: pair {i + 1}/{len(pairs)} (follower {p.follower}) spacing RMSE "
                     f"{f['spacing_rmse_m']:.2f} m ({f['spacing_nrmse_pct']:.1f} %)")
        fits.append(done[key])
    return fits


def _summary(fits: list[dict]) -> dict:
    def med(k):
        return statistics.median(f[k] for f in fits) if fits else None
    spread = [r for r in (f.get("accel_spread_ratio") for f in fits) if r is not None and math.isfinite(r)]
    return {"median_spacing_rmse_m": med("spacing_rmse_m"), "median_spacing_nrmse_pct": med("spacing_nrmse_pct"),
            "median_speed_rmse_m_s": med("speed_rmse_m_s"),
            "median_accel_spread_ratio": statistics.median(spread) if spread else None,
            "pairs_at_a_bound": sum(1 for f in fits if f["at_bound"]),
            "median_sensitivity": {k: sorted(f["sensitivity"][k] for f in fits)[len(fits) // 2]
                                   for k in fits[0]["sensitivity"]} if fits else {}}


def _action_setups(setup: FitSetup, step: float, action_steps) -> list[FitSetup]:
    """One setup per candidate action step (None or ``step``: SUMO acts every step)."""
    cands = sorted({round(a, 6) for a in (action_steps or (step,))})
    return [replace(setup, step=step, action_step=None if abs(a - step) < 1e-9 else a) for a in cands]


def _fit_model(setups: list[FitSetup], pairs: tuple[Pair, ...], seed: int, log: Path | None,
               progress: Callable[[str], None]) -> tuple[FitSetup, list[dict], list[dict]]:
    """Every pair fitted at every candidate action step; the candidate with the smallest median spacing
    RMSE is the model's (the action step is the drivers' reaction interval, chosen by the same fit)."""
    rows, best = [], None
    for setup in setups:
        act = setup.action_step or setup.step
        fits = _fit_all(setup, pairs, seed, log, progress)
        s = _summary(fits)
        rows.append({"action_step_s": act, **{k: s[k] for k in ("median_spacing_rmse_m", "median_spacing_nrmse_pct",
                                                              "median_accel_spread_ratio")}})
        progress(f"{setup.model}: action step {act:g} s: median spacing RMSE {s['median_spacing_rmse_m']:.3f} m")
        if best is None or s["median_spacing_rmse_m"] < best[2]:
            best = (setup, fits, s["median_spacing_rmse_m"])
    return best[0], best[1], rows


def calibrate_drivers(data, models=("idm", "w99"), *, min_duration: float = 20.0, step: float = 0.5,
                      lanes=None, seed: int = 0, out=None, setups: dict | None = None, action_steps=None,
                      population_fit: str = "independent", progress: Callable[[str], None] | None = None) -> dict:
    """Fit every model on every pair of ``data``; the report (also OUT/drivers.json when ``out``).

    action_steps: candidate SUMO action steps (s, multiples of ``step``; default: ``step`` alone); each
    is fitted on every pair and the one with the smallest median spacing RMSE is kept. population_fit:
    the population is the log-normal of the drivers' own fits (independent) or estimated hierarchically
    from them (hierarchical: ``calibration.cf_hier``)."""
    progress = progress or (lambda msg: print(msg, file=sys.stderr, flush=True))
    if population_fit not in POPULATION_FITS:
        raise ValueError(f"population fit {population_fit!r}: must be one of {', '.join(POPULATION_FITS)}")
    setups = setups or DEFAULT_SETUPS
    for m in models:
        if m not in setups:
            raise ValueError(f"--model {m}: unknown car-following model; allowed: {', '.join(setups)}")
    ps = extract_pairs(data, min_duration=min_duration, lanes=lanes)
    if len(ps.pairs) < 4:
        raise ValueError(f"{data}: {len(ps.pairs)} leader-follower pairs of at least {min_duration:g} s "
                         "(4 or more are needed for the population and the hold-out halves)")
    out = Path(out) if out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    report = {"format_version": DRIVERS_FORMAT, "data": str(data), "pairs": ps.report, "seed": seed,
              "models": {}}
    for m in models:
        cands = _action_setups(setups[m], step, action_steps)
        setup, fits, rows = _fit_model(cands, ps.pairs, seed, out / f"fits-{m}.jsonl" if out else None, progress)
        pop = (hierarchical_population(setup, fits, ps.pairs, progress=progress) if population_fit == "hierarchical"
               else population(setup, fits))
        progress(f"{m}: hold-out check (one parameter set fitted on each half of the pairs)")
        report["models"][m] = {"setup": _setup_dict(setup), "action_steps": rows, "fit": _summary(fits),
                               "population": pop,
                               "cross_validation": cross_validate(setup, list(ps.pairs), seed), "per_pair": fits}
        if m == "idm":
            progress("idm: headway noise (the drift of each driver's headway the recorded accelerations ask for)")
            report["models"][m]["noise"] = fit_noise(setup, fits, ps.pairs, seed=seed)
        if out:
            write_json(out / "drivers.json", report, indent=1)
    return report


def _setup_dict(setup: FitSetup) -> dict:
    return {"model": setup.model, "free": [list(f) for f in setup.free], "fixed": dict(setup.fixed),
            "step_s": setup.step, "action_step_s": setup.action_step or setup.step, "leader_length_m": setup.leader_length,
            "measure": setup.objective, "objective": OBJECTIVES[setup.objective],
            "optimiser": f"differential evolution (popsize {setup.popsize}, maxiter {setup.maxiter}, sobol init), "
                         "L-BFGS-B polish"}
