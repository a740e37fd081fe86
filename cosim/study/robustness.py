"""Robustness studies: a TOML definition -> independent runs on Dask -> a resumable results store.

A study file has a [study] table (name, seed, nx, horizon), a [defaults] table (scenarios, ics,
plants, controllers and perturbation axes) and one or more [[sweep]] tables; each sweep is the
product of its lists (missing keys come from [defaults]). Perturbation axes:

    tau_factor          plant tau = factor x design tau (model mismatch)          (0, 10]
    delay_s             sensor delay on the measured fields (s)                   [0, 120]
    noise               relative std of multiplicative sensor noise               [0, 0.5]
    q_max_factor        actuator limit: max outflow = factor x q*                 (1, 10]
    q_min_factor        actuator limit: min outflow = factor x q*                 [0, 1)
    quantization_veh_h  command rounded to multiples of this (veh/h)              [0, 3600]
    inflow_pulse        inflow demand pulse of this relative size                 (-0.5, 0.5)
    seed                seeds (sensor noise; SUMO)                                integers >= 0

Scenarios are preset names, calibration .json files, or "box:N": N points of the (lambda1, lambda2,
tau) box sampled by a scrambled Sobol sequence seeded by the study seed (Greenshields FD with
rho_m = 0.16 veh/m reproducing each lambda pair).

Results: <out>/results/<run_id>.parquet, one row per finished run (written atomically as it
finishes), <out>/runs/<run_id>.npz (t, rel_norm, q_cmd, q_out). A failed run is a row with status
"failed" and its error. --resume skips every run_id already in the store.
"""

from __future__ import annotations

import hashlib
import itertools
import contextlib
import json
import math
import time
import tomllib
import traceback
import warnings
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from cosim import metrics
from cosim.controllers import controller_names, make_controller, unknown_controller
from cosim.simulate import simulate
from cosim import costs, faults
from cosim.study.cluster import atomic_write, connect_scheduler, ignore_ctrl_c_in_workers, out_lock, save_artifact
from cosim.study.sumo_points import run_sumo_point
from cosim.scenarios import IC_NAMES, PLANTS, PRESETS, InitialCondition, Scenario, get_scenario
from cosim.sumo.scenarios import scenario_names as sumo_scenario_names
from models.control import Backstepping
from models.fd import Greenshields, fd_from_dict
from models.jsonio import write_json
from models.perturb import Quantized, SensorPerturbation

STUDY_DIR = Path(__file__).resolve().parent / "studies"

AXES = {  # name: (default, check, description of the range)
    "tau_factor": (1.0, lambda v: 0 < v <= 10, "in (0, 10]"),
    "delay_s": (0.0, lambda v: 0 <= v <= 120, "in [0, 120] s"),
    "noise": (0.0, lambda v: 0 <= v <= 0.5, "in [0, 0.5]"),
    "q_max_factor": (math.inf, lambda v: 1 < v <= 10 or math.isinf(v), "in (1, 10]"),
    "q_min_factor": (0.0, lambda v: 0 <= v < 1, "in [0, 1)"),
    "quantization_veh_h": (0.0, lambda v: 0 <= v <= 3600, "in [0, 3600] veh/h"),
    "inflow_pulse": (0.0, lambda v: -0.5 < v < 0.5, "in (-0.5, 0.5)"),
    "seed": (0, lambda v: float(v).is_integer() and v >= 0, "an integer >= 0"),
}
LIST_KEYS = ("scenarios", "ics", "plants", "controllers")
PULSE_START_S, PULSE_DURATION_S = 20.0, 30.0
SUCCESS_NORM = 1e-2  # a run succeeds when its relative norm stays below this before the horizon
BOX = {"lambda1": (3.0, 20.0), "lambda2": (3.0, 25.0), "tau": (20.0, 120.0)}


class StudyError(ValueError):
    """An invalid study definition: names the file, the key and the reason."""


@dataclass(frozen=True)
class Study:
    path: str
    name: str
    seed: int
    nx: int
    horizon: str | float
    runs: tuple[dict, ...]


def _err(path, key, reason):
    return StudyError(f"{path}: {key}: {reason}")


def resolve_study_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped = STUDY_DIR / f"{name_or_path}.toml"
    if shipped.is_file():
        return shipped
    names = sorted(q.stem for q in STUDY_DIR.glob("*.toml"))
    raise StudyError(f"{name_or_path}: no such study file or shipped study (shipped: {', '.join(names)})")


def _read_study_doc(path: Path) -> dict:
    """The study file's TOML tables (study, defaults, sweep only); StudyError for invalid TOML."""
    try:
        doc = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise StudyError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError:
        raise StudyError(f"{path}: binary content, not a TOML study file") from None
    for key in doc:
        if key not in ("study", "defaults", "sweep"):
            raise _err(path, key, "unknown table; allowed: study, defaults, sweep")
    return doc


def _study_header(path: Path, st: dict) -> tuple:
    """(name, seed, nx, horizon) of the [study] table, checked."""
    for key in st:
        if key not in ("name", "description", "seed", "nx", "horizon"):
            raise _err(path, f"study.{key}", "unknown key; allowed: name, description, seed, nx, horizon")
    name = st.get("name", path.stem)
    seed = st.get("seed", 0)
    if not (isinstance(seed, int) and seed >= 0):
        raise _err(path, "study.seed", f"must be an integer >= 0, got {seed!r}")
    nx = st.get("nx", 100)
    if not (isinstance(nx, int) and 8 <= nx <= 4000):
        raise _err(path, "study.nx", f"must be an integer in [8, 4000], got {nx!r}")
    horizon = st.get("horizon", "2tF")
    _horizon_seconds(horizon, 75.0, path, "study.horizon")
    return name, seed, nx, horizon


def _sweep_lists(path: Path, merged: dict, where: str, at, ctrl_names) -> dict:
    """The sweep's lists (controllers, plants, initial conditions, scenarios), every key and name checked."""
    for key in merged:
        if key not in AXES and key not in LIST_KEYS and key not in ("name", "horizon"):
            raise _err(path, at(key), f"unknown key; allowed: name, horizon, {', '.join(LIST_KEYS)}, "
                       f"{', '.join(AXES)}")
    lists = {}
    for key in LIST_KEYS:
        v = merged.get(key)
        if v is None:
            raise _err(path, f"{where}.{key}", "missing (give it in the sweep or in [defaults])")
        if not isinstance(v, list) or not v or not all(isinstance(s, str) for s in v):
            raise _err(path, at(key), f"must be a non-empty list of names, got {v!r}")
        lists[key] = v
    for c in lists["controllers"]:
        if c not in ctrl_names:
            raise _err(path, at("controllers"), str(unknown_controller(c)))
    for p in lists["plants"]:
        if p not in PLANTS + ("sumo",):
            raise _err(path, at("plants"), f"unknown plant {p!r}; allowed: {', '.join(PLANTS)}, sumo")
    for ic in lists["ics"]:
        if ic not in IC_NAMES:
            raise _err(path, at("ics"), f"unknown initial condition {ic!r}; allowed: {', '.join(IC_NAMES)}")
    return lists


def _check_sumo_sweep(path: Path, lists: dict, merged: dict, at, sumo_names) -> None:
    """The SUMO plant runs the SUMO scenarios only, in a sweep of its own, without the PDE-only axes."""
    if ("sumo" in lists["plants"]) != all(s in sumo_names for s in lists["scenarios"]) or (
            "sumo" in lists["plants"] and len(lists["plants"]) > 1):
        raise _err(path, at("plants"), f"the SUMO plant runs the SUMO scenarios ({', '.join(sumo_names)}) only, in a sweep of its own")
    if "sumo" in lists["plants"]:
        for key in ("tau_factor", "q_max_factor", "q_min_factor"):  # the inflow pulse runs on SUMO too
            if key in merged and any(v != AXES[key][0] for v in merged[key]):
                raise _err(path, at(key), "not available on the SUMO plant (the meter sets the actuator range)")
        if any(v < 0 for v in merged.get("inflow_pulse", ())):
            raise _err(path, at("inflow_pulse"), "a negative pulse is not available on the SUMO plant (its pulse "
                       "inserts extra vehicles; scheduled ones are not removed)")


def _sweep_scenarios(path: Path, names: list, at, seed: int, sumo_names) -> list[dict]:
    """The scenario dicts of a sweep's scenario names: SUMO scenarios, box:N design points, PDE presets,
    or calibration files next to the study file (each validated here, before any run)."""
    scenarios = []
    for s in names:
        if s in sumo_names:
            scenarios.append({"scenario": s})
        elif s.startswith("box:"):
            try:
                n = int(s[4:])
            except ValueError:
                n = 0
            if not 1 <= n <= 4096:
                raise _err(path, at("scenarios"), f"{s!r}: box:N needs 1 <= N <= 4096")
            scenarios += box_points(n, seed)
        elif s in PRESETS:
            scenarios.append({"scenario": s})
        elif s.endswith(".json") and (path.parent / s).is_file():
            cal = str((path.parent / s).resolve())
            try:  # a calibration file is validated here, before any run (not in every run that uses it)
                get_scenario(cal)
            except (ValueError, OSError) as e:
                raise _err(path, at("scenarios"), f"calibration file {s!r}: {e}") from None
            scenarios.append({"scenario": cal})
        else:
            raise _err(path, at("scenarios"), f"unknown scenario {s!r}; allowed: {', '.join(PRESETS)}, "
                       "box:N, or a calibration .json next to the study file")
    return scenarios


def _sweep_axes(path: Path, merged: dict, at) -> dict:
    """The sweep's value lists of every axis (default: the axis's default alone), each value in range."""
    axes = {}
    for key, (default, check, rng) in AXES.items():
        v = merged.get(key, [default])
        if not isinstance(v, list) or not v:
            raise _err(path, at(key), f"must be a non-empty list, got {v!r}")
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not check(x):
                raise _err(path, at(key), f"value {x!r} out of range: must be {rng}")
        axes[key] = v
    return axes


def load_study(name_or_path: str) -> Study:
    """Parse and validate a study; every run is checked before anything runs."""
    path = resolve_study_path(name_or_path)
    doc = _read_study_doc(path)
    name, seed, nx, horizon = _study_header(path, doc.get("study", {}))
    defaults = doc.get("defaults", {})
    sweeps = doc.get("sweep", [])
    if not isinstance(sweeps, list) or not sweeps:
        raise _err(path, "sweep", "a study needs at least one [[sweep]] table")

    ctrl_names = controller_names()
    runs = []
    for k, sw in enumerate(sweeps):
        sname = sw.get("name", f"sweep{k}")
        where = f"sweep[{k}] ({sname})"
        merged = {**defaults, **sw}

        def at(key, sw=sw, where=where):  # where a value came from: the sweep or [defaults]
            return f"{where}.{key}" if key in sw else f"defaults.{key}"
        lists = _sweep_lists(path, merged, where, at, ctrl_names)
        sumo_names = sumo_scenario_names()
        _check_sumo_sweep(path, lists, merged, at, sumo_names)
        scenarios = _sweep_scenarios(path, lists["scenarios"], at, seed, sumo_names)
        axes = _sweep_axes(path, merged, at)
        hz = sw.get("horizon", horizon)
        _horizon_seconds(hz, 75.0, path, f"{where}.horizon")
        for sc, ic, plant, ctrl in itertools.product(scenarios, lists["ics"], lists["plants"], lists["controllers"]):
            for combo in itertools.product(*axes.values()):
                spec = {"study": name, "sweep": sname, **sc, "ic": ic, "plant": plant, "controller": ctrl,
                        "nx": nx, "horizon": hz, **dict(zip(axes, combo))}
                spec["run_id"] = run_id(spec)
                runs.append(spec)
    ids = [r["run_id"] for r in runs]
    if len(set(ids)) != len(ids):
        dup = next(r for r in runs if ids.count(r["run_id"]) > 1)
        raise _err(path, f"sweep ({dup['sweep']})", "the same run appears twice: a value is repeated in a list")
    return Study(str(path), name, seed, nx, horizon, tuple(runs))


MAX_HORIZON_S = 86400.0  # one day of simulated time: the longest horizon a study run accepts
MAX_HORIZON_TF = 100.0


def _horizon_seconds(h, t_F: float, path="", key="horizon") -> float:
    if isinstance(h, (int, float)) and not isinstance(h, bool):
        if not (math.isfinite(h) and 0 < h <= MAX_HORIZON_S):
            raise _err(path, key, f"must be in (0, {MAX_HORIZON_S:g}] s, got {h!r}")
        return float(h)
    if isinstance(h, str) and h.endswith("tF"):
        try:
            f = float(h[:-2] or 1.0)
        except ValueError:
            f = -1.0
        if math.isfinite(f) and 0 < f <= MAX_HORIZON_TF:
            return max(f * t_F, 60.0)
        if f > 0:
            raise _err(path, key, f"must be at most {MAX_HORIZON_TF:g}tF, got {h!r}")
    raise _err(path, key, f"must be seconds or a multiple of t_F like '2tF', got {h!r}")


def run_id(spec: dict) -> str:
    body = {k: v for k, v in spec.items() if k not in ("run_id", "study")}
    return hashlib.sha1(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:16]


def box_points(n: int, seed: int) -> list[dict]:
    """n points of the (lambda1, lambda2, tau) box, scrambled Sobol, seeded."""
    from scipy.stats import qmc  # lazy: scipy.stats (0.4 s import) only to sample a study; `cosim --help` loads this module  # noqa: PLC0415

    with warnings.catch_warnings():  # balance is best for powers of 2; any n is a valid sample
        warnings.simplefilter("ignore", UserWarning)
        u = qmc.Sobol(d=3, scramble=True, seed=seed).random(n)
    lo = np.array([b[0] for b in BOX.values()])
    hi = np.array([b[1] for b in BOX.values()])
    pts = lo + u * (hi - lo)
    return [{"scenario": "box", "lambda1": float(round(a, 6)), "lambda2": float(round(b, 6)), "tau": float(round(c, 6))}
            for a, b, c in pts]


def box_scenario(lambda1: float, lambda2: float, tau: float) -> Scenario:
    """A Greenshields scenario (rho_m = 0.16 veh/m) with the given characteristic speeds."""
    v_f = 2 * lambda1 + lambda2
    rho_m = 0.16
    return Scenario(f"box({lambda1:.2f},{lambda2:.2f},{tau:.0f})", Greenshields(v_f, rho_m),
                    rho_m * (lambda1 + lambda2) / v_f, tau=tau)


# ---- one run --------------------------------------------------------------------------------------
def design_scenario(spec: dict) -> Scenario:
    if spec["scenario"] == "box":
        sc = box_scenario(spec["lambda1"], spec["lambda2"], spec["tau"])
        sc = sc.with_(ic=get_scenario("paper-nominal", ic=spec["ic"]).ic)
    else:
        sc = get_scenario(spec["scenario"], ic=spec["ic"])
    plant = "nonlinear" if spec["plant"] == "sumo" else spec["plant"]
    return sc.with_(plant=plant, nx=spec["nx"], T=_horizon_seconds(spec["horizon"], sc.model.t_F))


def plant_scenario(spec: dict, design: Scenario) -> Scenario:
    q = design.eq.q_star
    kw = {"tau": design.tau * spec["tau_factor"], "q_min": spec["q_min_factor"] * q,
          "q_max": spec["q_max_factor"] * q}
    if spec["inflow_pulse"]:
        kw["inflow_pulse"] = (spec["inflow_pulse"], PULSE_START_S, PULSE_DURATION_S)
    return design.with_(**kw)


@lru_cache(maxsize=64)
def _reference(plant_json: str):
    """Exact backstepping designed on the true plant, no sensor or actuator perturbation."""
    d = json.loads(plant_json)
    sc = _scenario_from_json(d)
    return simulate(sc.with_(q_min=0.0, q_max=math.inf), Backstepping(sc.model))


def _scenario_from_json(d: dict) -> Scenario:
    return Scenario(d["name"], fd_from_dict(d["fd"]), d["rho_star"], tau=d["tau"], L=d["L"],
                    ic=InitialCondition(d["ic"]["kind"], d["ic"]["amplitude"]), T=d["T"], dt=d["dt"], nx=d["nx"],
                    plant=d["plant"], q_min=d["q_min"], q_max=math.inf if d["q_max"] is None else d["q_max"],
                    inflow_pulse=None if d["inflow_pulse"] is None else tuple(d["inflow_pulse"]))


def run_one(spec: dict, artifacts_dir: str | None = None) -> dict:
    """Run one study point; never raises: a failure is a row with status 'failed' and the error."""
    t0 = time.perf_counter()
    row = {k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in spec.items()}
    row.update(status="ok", error="", convergence_time_s=np.nan, rel_norm_final=np.nan, rel_norm_max=np.nan,
               t_F_s=np.nan, T_s=np.nan, mse_rho=np.nan, mse_v=np.nan, fuel_pct=np.nan, comfort_pct=np.nan,
               ttt_pct=np.nan, saturated_steps=0, wall_s=np.nan, lambda1=np.nan, lambda2=np.nan)
    try:
        if spec["plant"] == "sumo":
            row.update(_run_sumo(spec, artifacts_dir))
        else:
            row.update(_run_pde(spec, artifacts_dir))
    except Exception as e:  # noqa: BLE001  (recorded, never aborts the study)
        row["status"] = "failed"
        row["error"] = f"{type(e).__name__}: {e}"
        row["traceback"] = traceback.format_exc(limit=6)
    row["wall_s"] = time.perf_counter() - t0
    return row


def _run_pde(spec: dict, artifacts_dir: str | None) -> dict:
    design = design_scenario(spec)
    sc = plant_scenario(spec, design)
    ctrl = make_controller(spec["controller"], design)
    if spec["noise"] or spec["delay_s"]:
        ctrl = SensorPerturbation(ctrl, spec["noise"], spec["delay_s"], seed=int(spec["seed"]))
    if spec["quantization_veh_h"]:
        ctrl = Quantized(ctrl, spec["quantization_veh_h"] / 3600.0)
    r = simulate(sc, ctrl)
    ref = _reference(json.dumps(sc.to_dict(), sort_keys=True, default=str))
    ct = metrics.convergence_time(r, SUCCESS_NORM)
    out = {"convergence_time_s": np.nan if ct is None else ct, "rel_norm_final": float(r.rel_norm[-1]),
           "rel_norm_max": float(r.rel_norm.max()), "t_F_s": design.model.t_F, "T_s": sc.T,
           "saturated_steps": int(r.meta["saturated_steps"]), "lambda1": design.model.lambda1,
           "lambda2": design.model.lambda2,
           "status": "ok" if ct is not None else "not-converged"}
    out.update({k: v for k, v in metrics.errors_vs(r, ref).items() if k in ("mse_rho", "mse_v")})
    out.update(metrics.indices_percent(r, ref))
    if artifacts_dir:
        save_artifact(artifacts_dir, spec["run_id"], t=r.t, rel_norm=r.rel_norm, q_cmd=r.q_cmd, q_out=r.q_out)
    return out


def run_and_store(spec: dict, out: str) -> dict:
    """run_one, its row written to the store by the worker itself (local clusters share the disk), so
    the client only counts; returns the run_id and status."""
    faults.worker_task()
    row = run_one(spec, str(Path(out) / "runs"))
    ResultStore(out).write(row)
    return {"run_id": row["run_id"], "status": row["status"]}


def _run_sumo(spec: dict, artifacts_dir: str | None) -> dict:
    return run_sumo_point({**spec, "pulse_window_s": (PULSE_START_S, PULSE_DURATION_S)}, artifacts_dir)


# ---- the store ---------------------------------------------------------------------------------------
class StoreWriteError(OSError):
    """A result that could not be written (a full disk): names the file; the command stops."""


class ResultStore:
    """A parquet dataset with one file per finished run, written atomically (complete or absent)."""

    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.results = self.out / "results"
        self.runs = self.out / "runs"
        self.pde_wall_s: list[float] = []  # the wall times of the PDE runs written by this process

    def done_ids(self) -> set[str]:
        if not self.results.is_dir():
            return set()
        return {p.stem for p in self.results.glob("*.parquet")}

    def write(self, row: dict) -> None:
        import pyarrow as pa  # lazy: pyarrow (0.1 s import) only when a result is stored; `cosim --help` loads this module  # noqa: PLC0415
        import pyarrow.parquet as pq  # lazy: pyarrow (0.1 s import) only when a result is stored; `cosim --help` loads this module  # noqa: PLC0415

        self.results.mkdir(parents=True, exist_ok=True)
        clean = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in row.items()}
        table = pa.Table.from_pylist([clean])  # pyarrow directly: ~10x cheaper than pandas
        final = self.results / f"{row['run_id']}.parquet"
        try:
            atomic_write(final, lambda f: pq.write_table(table, f), result=True)
        except OSError as e:
            raise StoreWriteError(f"{final}: the result of run {row['run_id']} could not be written "
                                  f"({e.strerror or e}); the runs stored before it are kept: free the disk "
                                  "and rerun with --resume") from None
        if row.get("plant") != "sumo" and row.get("status") != "failed":
            self.pde_wall_s.append(float(row["wall_s"]))

    def remove_partial(self) -> None:
        """Remove the temporary files of writes cut short (a killed process leaves its own)."""
        for p in self.results.glob(".*.tmp") if self.results.is_dir() else ():
            p.unlink(missing_ok=True)

    def load(self):
        import pandas as pd  # lazy: pandas (0.5 s import) only when the results are read; `cosim --help` loads this module  # noqa: PLC0415

        files = sorted(self.results.glob("*.parquet")) if self.results.is_dir() else []
        if not files:
            return pd.DataFrame()
        return pd.concat([pd.read_parquet(f) for f in files], ignore_index=True)


def run_study(study: Study, out: str | Path, workers: int = 2, scheduler: str | None = None,
              resume: bool = False, progress: bool = True, max_runs: int | None = None, client=None) -> dict:
    """Run every pending run of the study; returns counts and timing.

    workers = 0 runs serially in this process; otherwise a local Dask cluster of `workers` process
    workers (one thread each), or the existing cluster at `scheduler`.
    """
    if max_runs is not None and not (isinstance(max_runs, int) and max_runs >= 1):
        raise ValueError(f"max_runs must be an integer >= 1, got {max_runs!r}")
    if client is None and scheduler is not None:
        client = connect_scheduler(scheduler)  # before anything is written; closed below like our own
        own_remote = True
    else:
        own_remote = False
    with out_lock(out):  # one command at a time writes into `out`
        return _run_locked(study, ResultStore(out), workers, scheduler, resume, progress, max_runs, client,
                           own_remote)


def _run_locked(study, store, workers, scheduler, resume, progress, max_runs, client, own_remote) -> dict:
    """run_study once `out` is locked."""
    done = store.done_ids()
    if done and not resume:
        raise StudyError(f"{store.out}: holds results of {len(done)} runs; pass --resume to continue, or use "
                         "another --out")
    store.remove_partial()
    write_json(store.out / "study.json", {"path": study.path, "name": study.name, "seed": study.seed,
                                          "n_runs": len(study.runs)}, indent=2)
    pending = [r for r in study.runs if r["run_id"] not in done]
    if max_runs is not None:
        pending = pending[:max_runs]
    from tqdm import tqdm  # lazy: tqdm only when a study runs; `cosim --help` loads this module  # noqa: PLC0415

    bar = tqdm(total=len(pending), desc=f"study {study.name}", unit="run", disable=not progress)
    t0 = time.perf_counter()
    n_failed = 0
    art = str(store.runs)
    try:
        n_failed = _run_pending(study, store, pending, art, bar, workers, scheduler, client, own_remote)
    except KeyboardInterrupt:
        kept = len(store.done_ids() & {r["run_id"] for r in study.runs})
        raise StudyInterrupted(f"interrupted: {kept} of {len(study.runs)} runs are kept in {store.out} (each finished run "
                               "is stored as it completes); rerun the same command with --resume to do the "
                               f"{len(study.runs) - kept} others") from None
    finally:
        bar.close()
    wall = time.perf_counter() - t0
    costs.record("pde", store.pde_wall_s[-costs.KEEP:])  # for the plans of later studies (SUMO runs record themselves)
    return {"study": study.name, "n_runs": len(study.runs), "skipped_done": len(done & {r["run_id"] for r in study.runs}),
            "ran": len(pending), "failed": n_failed, "wall_s": wall,
            "runs_per_minute": 60.0 * len(pending) / wall if wall > 0 and pending else 0.0, "out": str(store.out)}


class StudyInterrupted(KeyboardInterrupt):
    """Ctrl-C during a study: the message says what was kept and how to resume."""


def _run_pending(study, store, pending, art, bar, workers, scheduler, client, own_remote) -> int:
    """Run the pending runs serially or on Dask; each finished row is stored at once. Returns the
    number of failed runs."""
    n_failed = n_stored = 0
    if workers == 0 and scheduler is None and client is None:
        for spec in pending:
            row = run_one(spec, art)
            store.write(row)
            n_stored += 1
            faults.after_result(n_stored)
            n_failed += row["status"] == "failed"
            bar.update()
    else:
        from dask.distributed import Client, LocalCluster, as_completed  # lazy: dask.distributed (0.5 s import) only for parallel runs; `cosim --help` loads this module  # noqa: PLC0415

        cluster = None
        own_client = client is None or own_remote
        if client is None and scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40)
            client = Client(cluster)
            ignore_ctrl_c_in_workers(client)
        # workers of a local cluster (ours, or a caller's client) write their rows themselves on the shared
        # disk; the workers of a remote scheduler return them to be written here
        local = scheduler is None
        by_key = {f"run-{s['run_id']}": s for s in pending}
        try:
            if local:
                futures = [client.submit(run_and_store, s, str(store.out), key=k, pure=False) for k, s in by_key.items()]
            else:
                futures = [client.submit(run_one, s, art, key=k, pure=False) for k, s in by_key.items()]
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                    if not local:
                        store.write(row)
                except StoreWriteError:  # the disk, not the run: stop (the run is redone on --resume)
                    raise
                except Exception as e:  # noqa: BLE001  (a worker died: record, continue)
                    spec = by_key[fut.key]
                    row = {**{k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in spec.items()},
                           "status": "failed", "error": f"worker: {type(e).__name__}: {e}"}
                    store.write(row)
                n_stored += 1
                faults.after_result(n_stored)
                n_failed += row["status"] == "failed"
                bar.update()
        finally:
            if own_client:
                with contextlib.suppress(Exception):
                    client.close()
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close()
    return n_failed
