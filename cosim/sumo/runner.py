"""One SUMO closed loop: ``run_sumo(config, controller, T, dt, seed, out_dir) -> cosim.loop.Result``.

The controller is any object with ``command(t, measurement) -> q_out`` (veh/s, or named actuators
{"inlet": q_in, "outlet": q_out}) and ``reset()`` (``models.control`` controllers, or
``ConstantOutflow`` for the open loop). ``SumoLoopPlant`` is the SUMO plant as the loop's
``cosim.loop.Plant``; ``run_sumo`` builds it and runs the project's one loop
(``cosim.loop.closed_loop``): every control period dt the plant is measured (Edie fields of the last
window), the controller commands the segment outflow, and the ramp meter realizes it for dt seconds.
The run's figures are ``cosim.metrics.sumo_summary`` of the Result.

libsumo runs one simulation per process; ``run_sumo_isolated`` runs ``run_sumo`` in a fresh spawned
process (the controller and the config must be picklable) so that several runs, or a run inside a
test session, do not share libsumo's global state.

Failures (the contract, see ``run_sumo``): a failure before control starts (network, SUMO start,
warm-up) propagates as it is (SumoStartError, FileNotFoundError, RuntimeError) with the plant
closed; a failure after control has started (the controller raising, a SUMO/libsumo error) closes
the plant, keeps every completed control period as a normal result marked
``summary["complete"] = False`` with the error, saves it to out_dir if given, and raises
``SumoRunError`` carrying it as ``.partial`` (or returns it with ``on_error="return"``).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import math
import multiprocessing
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.edie import edie_fields
from cosim import costs
from cosim.loop import InflowPulse, Result, closed_loop
from models.control import Backstepping, ConstantOutflow
from models.fd import DesignModel, Equilibrium
from models.jsonio import dumps
from cosim.metrics import sumo_summary
from sumo_net.demand import DemandProfile

from .backend import SumoStartError
from .config import SumoPlantConfig
from .detector_sensing import interval
from .plant import SumoPlant
from .scenarios import scenario_calibration
from .sensing import fine_time_edges, no_fields

__all__ = ["ScheduledOutflow", "SumoRunError", "SumoStartError", "run_sumo", "run_sumo_isolated",
           "measure_capacity", "save_result", "SumoLoopPlant"]

class SumoRunError(RuntimeError):
    """A SUMO closed loop failed after control had started.

    partial: the ``cosim.loop.Result`` of the completed control periods (the fields and extras of a
    complete ``run_sumo`` result, summary["complete"] = False, summary["error"] = the failure); it was saved to out_dir
    when one was given. The message names the original error (also chained as __cause__ in the
    process where it happened)."""

    def __init__(self, message: str, partial: Result | None = None):
        super().__init__(message, partial)
        self.partial = partial

    def __str__(self) -> str:
        return str(self.args[0])


class ScheduledOutflow:
    """Open loop with a piecewise-constant command: values[k] (veh/s) from times[k] (s) on
    (times increasing, times[0] = 0); e.g. steps of the outflow for identification runs."""

    def __init__(self, times, values, name: str = "scheduled"):
        self.times = np.asarray(times, dtype=float)
        self.values = np.asarray(values, dtype=float)
        if self.times.shape != self.values.shape or self.times.ndim != 1 or self.times.size == 0:
            raise ValueError("times and values must be 1-D arrays of the same non-zero length")
        if self.times[0] != 0.0 or np.any(np.diff(self.times) <= 0):
            raise ValueError("times must start at 0 and increase")
        if not np.all(np.isfinite(self.values) & (self.values >= 0)):
            raise ValueError("values must be finite and >= 0 (veh/s)")
        self.name = name

    def command(self, t: float, m) -> float:
        k = int(np.searchsorted(self.times, t + 1e-9, side="right")) - 1
        return float(self.values[max(k, 0)])

    def reset(self) -> None:
        pass


def _fine_fields(traj: dict, x_edges: np.ndarray, T: float, dt_fine: float, partial: bool = False):
    t_edges = fine_time_edges(T, dt_fine, partial)
    if t_edges is None or traj is None:  # a run interrupted before one fine cell was complete
        return no_fields(x_edges)
    return edie_fields(traj["vehicle_id"], traj["t"], traj["x"], x_edges, t_edges)


def _plant_fine_fields(plant, traj, T: float, dt_fine: float, partial: bool):
    """The fine fields: from the trajectory samples, or, when the plant senses by SUMO's cell detectors
    (``SensingParams.source = "detectors"``), from the detectors' intervals (the same Edie totals)."""
    if plant.config.sensing.source == "detectors":
        return plant.detector_grid(T, dt_fine, partial=partial)
    return _fine_fields(traj, plant.x_edges, T, dt_fine, partial=partial)


LIMIT = "_limit"  # an actuator name ending in it commands a zone's speed limit (m/s) directly
GANTRY_LOGS = ("q_gantries_cmd", "v_limit_gantries", "rho_gantries", "q_gantries")


def plant_actuators(network) -> tuple[str, ...]:
    """The SUMO plant's actuators: outlet (the meter) and inlet (the zone before x = 0) always (the plant
    refuses an inlet command without a zone); with gantries, gantry1, gantry2, ... (the flow across each,
    veh/s) and, on a network with zones, <zone>_limit for inlet and every gantry (the speed limit, m/s)."""
    g = tuple(f"gantry{k + 1}" for k in range(len(network.gantries)))
    limits = tuple(a + LIMIT for a in ("inlet", *g)) if network.has_vsl else ()
    return ("outlet", "inlet", *g, *limits)


class SumoLoopPlant:
    """The SUMO plant as the loop's ``cosim.loop.Plant``: ``SumoPlant`` (state on the object: SUMO) with
    actuators outlet (the meter realizes the outflow) and inlet (the VSL zone; refused by the plant
    without one). step returns the achieved outflow at x = L and inflow at x = 0 (veh/s, the period's
    crossing counts). close stops SUMO and keeps what it read; extras(periods_done, complete) are the
    per-period logs, the fine Edie fields on dt_fine cells, the induction loops' counts, the signal log,
    SUMO's totals (and the trajectories with keep_trajectories); see ``run_sumo`` for the keys.
    set_inflow_boost(f): extra mainline vehicles at (f - 1) times the mainline demand of the time, Poisson
    arrivals drawn from the run's seed (``SumoPlant.set_inflow_boost``), for ``cosim.loop.InflowPulse``."""

    actuators = ("outlet", "inlet")
    defaults: dict = {}

    def __init__(self, config: SumoPlantConfig, work_dir=None, *, T: float, dt_fine: float = 10.0,
                 keep_trajectories: bool = False):
        self.config = config
        self.actuators = plant_actuators(config.network)
        self.plant = SumoPlant(config, work_dir=work_dir)
        self.x = self.plant.x
        self.dx = float(self.plant.x_edges[1] - self.plant.x_edges[0])
        self.T, self.dt_fine, self.keep_trajectories = float(T), float(dt_fine), bool(keep_trajectories)
        self._dt = None
        self._q: list[np.ndarray] = []
        self._kept = None

    @property
    def t(self) -> float:
        return self.plant.t

    def reset(self, seed: int = 0) -> None:
        self._q, self._kept, self._dt = [], None, None
        self.plant.reset(seed)

    def measure(self):
        m = self.plant.measure()
        self._q.append(m.q)
        return m

    def step(self, commands, dt: float) -> dict:
        q_in = commands.get("inlet")
        self._dt = dt
        flows = {a: float(q) for a, q in commands.items() if a.startswith("gantry") and not a.endswith(LIMIT)}
        limits = {a[: -len(LIMIT)]: float(v) for a, v in commands.items() if a.endswith(LIMIT)}
        self.plant._step_period(float(commands["outlet"]), dt, q_in=None if q_in is None else float(q_in),
                        gantries=flows or None, limits=limits or None)
        lg = self.plant.log
        out = {"outlet": lg["q_out"][-1], "inlet": lg["q_in"][-1]}
        if "q_gantries" in lg:  # the flow across each gantry, and the limit in force at every zone
            out.update(zip((g.name for g in self.plant._gantries), lg["q_gantries"][-1]))
            out.update(zip((g.name + LIMIT for g in self.plant._gantries), lg["v_limit_gantries"][-1]))
        if f"inlet{LIMIT}" in self.actuators:
            out[f"inlet{LIMIT}"] = lg["v_limit"][-1]
        return out

    def set_inflow_boost(self, factor: float | None) -> None:
        self.plant.set_inflow_boost(factor)

    def close(self) -> None:
        p = self.plant
        if self._kept is None and p.started and p.running:
            # integer vehicle indices for the fine fields (sorting strings costs more); names at the end
            self._kept = {"traj": p.trajectories(names=False), "signal": p.signal_log(),
                          "log": {k: np.asarray(v, dtype=float) for k, v in p.log.items()}}
        p.close()

    def meta(self, record: dict) -> dict:
        return {"config": self.config.to_dict()}

    def extras(self, periods_done: int, complete: bool) -> dict:
        p, n_done = self.plant, periods_done
        kept = self._kept or {"traj": None, "signal": None, "log": {}}
        totals = p.totals() if p.started else {}  # emissions are complete after close
        dt = self._dt or 0.0
        T_done = n_done * dt
        traj, log = kept["traj"], kept["log"]
        if not complete and traj is not None:
            keep = traj["t"] <= T_done + 1e-9  # samples of the interrupted period are dropped
            traj = {k: v[keep] for k, v in traj.items()}
        fine = _plant_fine_fields(p, traj, T_done if not complete else self.T, self.dt_fine, partial=not complete)
        nx = p.x.size
        q = self._q[: n_done + 1]
        per = ("rate_cmd", "q_in", "q_bottleneck", "ramp_flow", "ramp_queue", "main_pending",
               "override_share", "q_in_cmd", "v_limit", "rho_zone",
               *(k for k in GANTRY_LOGS if k in log))  # (n, gantries) with gantries only
        out = {
            "q": np.stack(q) if q else np.zeros((0, nx)),
            **{k: log.get(k, np.zeros(0))[:n_done] for k in per},
            "t_fine": fine.t_centres,
            "rho_fine": fine.density,
            "v_fine": fine.speed,
            "q_fine": fine.flow,
        }
        if kept["signal"] is not None:  # the meter's signal over the whole run (SUMO time), e.g. to replay it in SUMO alone
            out["signal_t"], out["signal_state"] = kept["signal"]
        loops = p.loop_data
        if loops is not None and dt > 0:
            out["loop_q_in"] = loops.per_period("in", p.t0, dt, n_done) / dt
            out["loop_q_out"] = loops.per_period("out", p.t0, dt, n_done) / dt
            if self.config.vehicles == "sensed":  # the sensed vehicles do not reach the count point: SUMO's loops there
                out["q_bottleneck"] = loops.per_period("bn", p.t0, dt, n_done) / dt
        out["totals"] = {k: (v.item() if isinstance(v, np.generic) else v) for k, v in totals.items()}
        if p.pulse_vehicles:
            out["pulse_vehicles"] = int(p.pulse_vehicles)
        if self.keep_trajectories and traj is not None:
            out["trajectories"] = {**traj, "vehicle_id": p.vehicle_names(traj["vehicle_id"])}
        return out


def _run_config(config: SumoPlantConfig, T: float, dt: float, on_error: str, keep_trajectories: bool):
    """(the plant config of the run: demand horizon over warm-up + T, loop period set; periods);
    ValueError for invalid arguments."""
    if not (math.isfinite(T) and T > 0 and math.isfinite(dt) and dt > 0):
        raise ValueError(f"need positive T and dt (s), got T={T!r}, dt={dt!r}")
    if on_error not in ("raise", "return"):
        raise ValueError(f"on_error must be 'raise' or 'return', got {on_error!r}")
    if keep_trajectories and config.sensing.source == "detectors":
        raise ValueError("keep_trajectories needs the trajectory samples: sensing source 'detectors' reads none")
    n = int(round(T / dt))
    if abs(n * dt - T) > 1e-6 * max(T, 1.0):
        raise ValueError(f"T = {T} s is not a whole number of control periods dt = {dt} s")
    horizon = config.warmup + T + 60.0
    config = replace(config, demand=replace(config.demand, horizon=horizon))
    if config.loops and config.loop_period is None:
        config = replace(config, loop_period=_loop_period(config.warmup, dt, config.step_length))
    return config, n


def _run_timings(res: Result, plant_timings: dict, warmup: float, wall: float, n_done: int, T_done: float) -> dict:
    """The run's timings: wall, controller, set-up, warm-up and control-loop seconds and the real-time factors."""
    t_setup = plant_timings.get("setup_s", math.nan)
    t_warm = plant_timings.get("warmup_s", math.nan)
    loop_s = res.timings["wall_s"]
    ctrl_time = res.timings["controller_s"]
    return {
        "wall_s": wall, "controller_s": ctrl_time, "per_step_controller_s": ctrl_time / max(n_done, 1),
        "setup_s": t_setup, "warmup_s": t_warm, "control_loop_s": loop_s,
        # real-time factors: simulated s per wall s, of the controlled run alone and with the warm-up
        "rtf": T_done / loop_s if loop_s > 0 else math.nan,
        "rtf_with_warmup": (warmup + T_done) / (t_warm + loop_s) if t_warm + loop_s > 0 else math.nan,
        "rtf_wall": (warmup + T_done) / wall if wall > 0 else math.nan,
    }


def run_sumo(
    config: SumoPlantConfig,
    controller,
    T: float,
    dt: float,
    seed: int = 0,
    out_dir: str | Path | None = None,
    *,
    dt_fine: float = 10.0,
    keep_trajectories: bool = False,
    on_error: str = "raise",
    inflow_pulse: tuple[float, float, float] | None = None,
) -> Result:
    """Run one SUMO closed loop for T seconds at control period dt (s) through the one loop
    (``cosim.loop.closed_loop`` on ``SumoLoopPlant``) and summarize it (``cosim.metrics.sumo_summary``).

    config: the plant (network, demand, meter, sensing, warm-up); its demand horizon is extended to
    cover warm-up + T. seed: demand draw and SUMO --seed. out_dir: SUMO's work folder (network,
    demand, tripinfo/summary outputs) and, if given, ``sumo_result.npz`` + ``sumo_result.json``
    (``Result.save``). inflow_pulse: (relative size, start s, duration s) of extra mainline demand
    (``cosim.loop.InflowPulse``).

    Returns a ``cosim.loop.Result`` r; its fields (r.t, r.q_cmd, r.summary, ...) and its extras
    (r.extras["v_fine"], ...) are:
      t (n+1,) measurement times (s, 0 = control start); x (nx,) cell centres (m);
      rho, v (n+1, nx) and extras q: Edie fields seen by the controller (veh/m, m/s, veh/s);
      q_cmd, q_out (n,): commanded outflow, achieved outflow at x = L; commands["inlet"] / q_in_cmd:
        the commanded inflow (NaN / None without an inlet command);
      extras rate_cmd, q_in, q_bottleneck, ramp_flow, ramp_queue, main_pending (n,): per period
        metering rate, inflow at x = 0, bottleneck discharge, achieved ramp flow (veh/s), mean ramp
        queue (veh), mainline vehicles waiting to be inserted; q_in_cmd, v_limit, rho_zone (n,):
        commanded inflow (veh/s, NaN without an inlet command), speed limit of the VSL zone in force (m/s)
        and its density (veh/m) during the period (NaN without a zone);
      t_fine (m,), rho_fine, v_fine, q_fine (m, nx): Edie fields from all trajectory samples on
        dt_fine cells (for space-time plots; v NaN where empty);
      loop_q_in, loop_q_out (n,): SUMO's induction-loop counts per period at x = 0 and x = L, all
        lanes (veh/s; with config.loops, the default); totals: ``SumoPlant.totals``;
      summary: scalar figures (``cosim.metrics.sumo_summary``) plus complete (bool), error (None or
        "Type: message"), periods_done, periods_planned; meta: config, seed, controller, T, dt, T_done,
        timings (wall_s, setup_s, warmup_s, control_loop_s, controller_s, rtf = T_done /
        control_loop_s, rtf_with_warmup, rtf_wall), error_traceback on failure;
      trajectories (if keep_trajectories): vehicle_id, t, x, v, lane samples.

    Failures: before control starts (network build, SUMO start, warm-up) the error propagates as
    it is (SumoStartError, FileNotFoundError, RuntimeError, ...), the plant closed. After control
    has started (the controller raising, SUMO or libsumo failing, KeyboardInterrupt) the plant is
    closed, the completed periods are assembled into the result above (the interrupted period is
    dropped; summary["complete"] = False), saved to out_dir if given, and then
    ``SumoRunError(message, partial)`` is raised from the original error (on_error="raise") or the
    partial result is returned (on_error="return"); a KeyboardInterrupt is re-raised as it is after
    saving.
    """
    config, n = _run_config(config, T, dt, on_error, keep_trajectories)
    t_all = time.perf_counter()
    sumo = SumoLoopPlant(config, out_dir, T=T, dt_fine=dt_fine, keep_trajectories=keep_trajectories)
    plant = sumo if inflow_pulse is None else InflowPulse(sumo, *inflow_pulse)
    t_wall = time.perf_counter()
    failure: BaseException | None = None
    try:
        res = closed_loop(plant, controller, T, dt, seed=seed, scenario={"plant": "sumo", **config.to_dict()})
    except (Exception, KeyboardInterrupt) as e:
        res = getattr(e, "partial", None)
        if res is None:  # before control started: as it is (the plant closed)
            sumo.close()
            raise
        failure = e
    wall = time.perf_counter() - t_wall
    n_done = res.summary["periods_done"]
    T_done = n_done * dt
    summary = {**sumo_summary(res), **res.summary}  # the run's figures, then the loop's status keys
    timings = _run_timings(res, sumo.plant.timings, config.warmup, wall, n_done, T_done)
    meta = {k: v for k, v in res.meta.items() if k != "error_traceback"}
    meta.update({"seed": int(seed), "controller": res.controller, "T": T, "dt": dt, "T_done": T_done,
                 "timings": timings})
    if "error_traceback" in res.meta:
        meta["error_traceback"] = res.meta["error_traceback"]
    res = replace(res, summary=summary, timings={**timings, "dt": dt, "steps": n}, meta=meta)
    if out_dir is not None:
        save_result(res, Path(out_dir))
    if failure is None:  # what the plans of later commands estimate their time from
        costs.record_sumo(config.warmup + T_done, time.perf_counter() - t_all)
    if failure is not None:
        if isinstance(failure, KeyboardInterrupt):
            failure.partial = res  # the summarized partial result (the loop attached the raw one)
            raise failure
        if on_error == "raise":
            where = f"; partial result saved in {out_dir}" if out_dir is not None else ""
            raise SumoRunError(
                f"SUMO run failed after {n_done} of {n} control periods (t = {T_done:g} s): "
                f"{res.summary['error']}{where}", res) from failure
    return res


def _loop_period(warmup: float, dt: float, h: float) -> float:
    """Largest whole number of SUMO steps h dividing both the warm-up and the control period."""
    return interval(warmup, h, dt) if int(round(dt / h)) > 0 else dt


def save_result(res: Result, folder: Path) -> tuple[Path, Path]:
    """Write folder/sumo_result.npz (arrays) and folder/sumo_result.json (summary + meta): ``Result.save``
    (format 2; ``Result.load(folder / "sumo_result")`` reads it back)."""
    return res.save(Path(folder) / "sumo_result")


def measure_capacity(config: SumoPlantConfig | None = None, seed: int = 0, T: float = 1800.0,
                     warmup: float = 600.0, mainline_demand: float = 1.3) -> dict:
    """Measure the bottleneck discharge capacity C (veh/s) of ``config``'s network and vehicle types.

    The ramp is closed (no ramp demand) and the mainline is oversaturated (``mainline_demand`` veh/s,
    above what the lane drop can pass), so a queue stands upstream of the lane drop and the flow 100 m
    into the bottleneck edge is its queue discharge rate. After ``warmup`` s it is averaged over T s
    in 60 s periods. Returns capacity (veh/s), capacity_veh_h, the standard error of the mean
    (veh/s, from the 60 s counts), and queued (whether the segment end was congested, i.e. the
    measurement is a discharge, not a demand).
    Run it in its own process (libsumo): ``run_sumo_isolated``-style, or from a script.
    """
    config = config or SumoPlantConfig()
    demand = replace(config.demand, mainline=DemandProfile.constant(mainline_demand),
                     ramp=DemandProfile.constant(0.0))
    cfg = replace(config, demand=demand, warmup=warmup)
    out = run_sumo(cfg, ConstantOutflow(0.0, name="capacity"), T=T, dt=60.0, seed=seed)
    qb = out.extras["q_bottleneck"]
    v_end = out.v[1:, -4:]
    return {
        "capacity": float(qb.mean()),
        "capacity_veh_h": float(qb.mean() * 3600.0),
        "stderr": float(qb.std(ddof=1) / np.sqrt(qb.size)) if qb.size > 1 else math.nan,
        "queued": bool(np.nanmean(v_end) < 15.0),
        "seed": seed,
        "T": T,
    }


def _run_in_child(kwargs: dict) -> Result:
    c = kwargs["controller"]
    if not hasattr(c, "command") and callable(c):
        kwargs = dict(kwargs, controller=c())
    return run_sumo(**kwargs)


def run_sumo_isolated(config: SumoPlantConfig, controller, T: float, dt: float, seed: int = 0,
                      out_dir: str | Path | None = None, **kw) -> Result:
    """``run_sumo`` in a fresh spawned process (libsumo allows one simulation per process).

    controller: a picklable controller, or a picklable zero-argument factory that builds it in the
    child (e.g. ``functools.partial(Backstepping, design_model)`` for controllers holding lambdas).
    """
    ctx = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as ex:
        fut = ex.submit(_run_in_child, dict(config=config, controller=controller, T=T, dt=dt, seed=seed,
                                            out_dir=out_dir, **kw))
        return fut.result()


def main(argv: list[str] | None = None) -> int:
    """``python -m cosim.sumo.runner``: one open-loop run (or a capacity measurement) on the default
    plant, summary printed as JSON. (The project's CLI is ``cosim sumo``; this is for docs/sumo.md.)"""
    ap = argparse.ArgumentParser(prog="python -m cosim.sumo.runner", description=main.__doc__)
    ap.add_argument("--T", type=float, default=1800.0, help="controlled horizon (s)")
    ap.add_argument("--dt", type=float, default=30.0, help="control period (s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--q-out", type=float, default=0.75, help="constant commanded outflow (veh/s)")
    ap.add_argument("--capacity", action="store_true", help="measure the bottleneck capacity instead")
    ap.add_argument("--backstepping", action="store_true",
                    help="closed loop: models.control.Backstepping designed from the shipped calibration of sumo-strong-waves (= SumoPlantConfig(), the plant of this command)")
    ap.add_argument("--out", default=None, help="folder for SUMO's files and sumo_result.npz/json")
    a = ap.parse_args(argv)
    if a.capacity:
        res = measure_capacity(seed=a.seed, T=a.T)
    else:
        ctrl = ConstantOutflow(a.q_out)
        if a.backstepping:
            from calibration.calibrate import load_calibration  # lazy: it loads pandas and scipy.optimize

            fd, rho_star, d = load_calibration(scenario_calibration("sumo-strong-waves"))  # = SumoPlantConfig()
            eq = d["equilibrium"]
            ctrl = Backstepping(DesignModel(Equilibrium(fd, rho_star), tau=eq["tau"], L=eq["L"]))
        out = run_sumo(SumoPlantConfig(), ctrl, T=a.T, dt=a.dt, seed=a.seed, out_dir=a.out)
        res = {**out.summary, "timings": out.meta["timings"], "controller": out.meta["controller"],
               "q_cmd_min": float(out.q_cmd.min()), "q_cmd_max": float(out.q_cmd.max())}
    print(dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
