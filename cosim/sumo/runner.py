"""One SUMO closed loop: ``run_sumo(config, controller, T, dt, seed, out_dir) -> dict``.

The controller is any object with ``command(t, measurement) -> q_out`` (veh/s) and ``reset()``
(``models.control`` controllers, or ``ConstantOutflow`` for the open loop). Every control period dt
the plant is measured (Edie fields of the last window), the controller commands the segment outflow,
and the ramp meter realizes it for dt seconds.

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

import concurrent.futures
import json
import math
import multiprocessing
import time
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np

from .metering import tracking_error
from .plant import SumoPlant, SumoPlantConfig, SumoStartError

__all__ = ["ConstantOutflow", "ScheduledOutflow", "SumoRunError", "SumoStartError", "run_sumo",
           "run_sumo_isolated", "measure_capacity", "stop_and_go_waves", "wave_metrics", "summarize", "save_result"]

V_SLOW = 20.0 / 3.6  # m/s: "slow" threshold of the time-share metrics (20 km/h)
INLET_LENGTH = 200.0  # m: the inlet part of the segment, what the waves leave upstream


class SumoRunError(RuntimeError):
    """A SUMO closed loop failed after control had started.

    partial: the result of the completed control periods (the keys of a complete ``run_sumo``
    result, summary["complete"] = False, summary["error"] = the failure); it was saved to out_dir
    when one was given. The message names the original error (also chained as __cause__ in the
    process where it happened)."""

    def __init__(self, message: str, partial: dict | None = None):
        super().__init__(message, partial)
        self.partial = partial

    def __str__(self) -> str:
        return str(self.args[0])


class ConstantOutflow:
    """Open loop: a constant commanded outflow q (veh/s)."""

    def __init__(self, q: float, name: str = "open-loop"):
        if not (math.isfinite(q) and q >= 0):
            raise ValueError(f"q must be finite and >= 0 (veh/s), got {q!r}")
        self.q = float(q)
        self.name = name

    def command(self, t: float, m) -> float:
        return self.q

    def reset(self) -> None:
        pass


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


def stop_and_go_waves(v: np.ndarray, v_stop: float = 5.0, v_go: float = 10.0) -> dict:
    """Stop-and-go waves in a speed field v[t, x] (m/s) by hysteresis at every cell.

    A wave at a cell is a passage from above v_go to below v_stop (a stop after going); its
    amplitude is the highest speed since the previous stop minus the lowest speed in the stop.
    Returns count (waves per cell, averaged over cells), amplitude (m/s, mean over all waves; NaN if
    none) and the total number of waves.
    """
    v = np.asarray(v, dtype=float)
    if v.ndim != 2:
        raise ValueError(f"speed field must be 2-D [t, x], got shape {v.shape}")
    if not v_stop < v_go:
        raise ValueError("need v_stop < v_go")
    amps: list[float] = []
    total = 0
    for j in range(v.shape[1]):
        state, vmax, vmin = None, -np.inf, np.inf
        for s in v[:, j]:
            if not np.isfinite(s):
                continue
            if state == "stop":
                vmin = min(vmin, s)
                if s > v_go:
                    amps.append(vmax - vmin)
                    state, vmax, vmin = "go", s, np.inf
            else:
                vmax = max(vmax, s)
                if state is None and s > v_go:
                    state = "go"
                if state == "go" and s < v_stop:
                    total += 1
                    state, vmin = "stop", s
        if state == "stop":
            amps.append(vmax - vmin)
    return {
        "count": total / max(v.shape[1], 1),
        "amplitude": float(np.mean(amps)) if amps else math.nan,
        "total": total,
    }


def wave_metrics(v: np.ndarray, x: np.ndarray, inlet_length: float = INLET_LENGTH, v_slow: float = V_SLOW,
                 prefix: str = "") -> dict:
    """Wave figures of a speed field v[t, x] (m/s) on cells centred at x (m, 0 = segment start), on
    the whole field and on its inlet (cells with centre x < inlet_length: what leaves the segment
    upstream; the fine fields start at x = 0, the buffer edge before it is not sampled).

    Keys (with ``prefix``): speed_std (m/s, over all finite cells), waves_per_cell, wave_amplitude
    (m/s) and wave_amplitude_kmh (``stop_and_go_waves``), slow_share (share of finite cells with
    v < v_slow: the share of time below 20 km/h, averaged over the cells); the same with ``inlet_``
    in front for the inlet cells, and inlet_length_m."""
    v = np.asarray(v, dtype=float)
    x = np.asarray(x, dtype=float)
    if v.ndim != 2 or v.shape[1] != x.size:
        raise ValueError(f"speed field must be [t, x] with {x.size} cells, got shape {v.shape}")
    if not (inlet_length > 0 and v_slow > 0):
        raise ValueError(f"need inlet_length > 0 (m) and v_slow > 0 (m/s), got {inlet_length!r}, {v_slow!r}")

    def figures(f):
        fin = f[np.isfinite(f)]
        w = stop_and_go_waves(f) if f.shape[1] else {"count": math.nan, "amplitude": math.nan}
        return {"speed_std": float(np.std(fin)) if fin.size else math.nan,
                "waves_per_cell": float(w["count"]),
                "wave_amplitude": float(w["amplitude"]),
                "wave_amplitude_kmh": float(w["amplitude"]) * 3.6,
                "slow_share": float(np.mean(fin < v_slow)) if fin.size else math.nan}

    out = figures(v)
    out.update({f"inlet_{k}": val for k, val in figures(v[:, x < inlet_length]).items()})
    out["inlet_length_m"] = float(inlet_length)
    return {f"{prefix}{k}": val for k, val in out.items()}


def _fine_fields(traj: dict, x_edges: np.ndarray, T: float, dt_fine: float, partial: bool = False):
    from calibration.edie import EdieFields, edie_fields

    n_t = int(math.floor(T / dt_fine + 1e-9)) if partial else max(int(round(T / dt_fine)), 1)
    if n_t < 1 or traj is None:  # a run interrupted before one fine cell was complete
        z = np.zeros((0, x_edges.size - 1))
        return EdieFields(x_edges=x_edges, t_edges=np.zeros(1), tts=z, ttd=z)
    t_edges = np.linspace(0.0, n_t * dt_fine, n_t + 1)
    return edie_fields(traj["vehicle_id"], traj["t"], traj["x"], x_edges, t_edges)


def _plant_fine_fields(plant, traj, T: float, dt_fine: float, partial: bool):
    """The fine fields: from the trajectory samples, or, when the plant senses by SUMO's cell detectors
    (``SensingParams.source = "detectors"``), from the detectors' intervals (the same Edie totals)."""
    if plant.config.sensing.source == "detectors":
        return plant.detector_grid(T, dt_fine, partial=partial)
    return _fine_fields(traj, plant.x_edges, T, dt_fine, partial=partial)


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
) -> dict:
    """Run one SUMO closed loop for T seconds at control period dt (s) and summarize it.

    config: the plant (network, demand, meter, sensing, warm-up); its demand horizon is extended to
    cover warm-up + T. seed: demand draw and SUMO --seed. out_dir: SUMO's work folder (network,
    demand, tripinfo/summary outputs) and, if given, ``sumo_result.npz`` + ``sumo_result.json``.

    Returns a dict with
      t (n+1,) measurement times (s, 0 = control start); x (nx,) cell centres (m);
      rho, v, q (n+1, nx): Edie fields seen by the controller (veh/m, m/s, veh/s);
      q_cmd, rate_cmd, q_out, q_in, q_bottleneck, ramp_flow, ramp_queue, main_pending (n,): per period
        commanded outflow, metering rate, achieved outflow at x = L, inflow at x = 0, bottleneck
        discharge, achieved ramp flow (veh/s), mean ramp queue (veh), mainline vehicles waiting to
        be inserted; q_in_cmd, v_limit, rho_zone (n,): commanded inflow (veh/s, NaN without an inlet
        command), speed limit of the VSL zone in force (m/s) and its density (veh/m) during the period
        (NaN without a zone);
      t_fine (m,), rho_fine, v_fine, q_fine (m, nx): Edie fields from all trajectory samples on
        dt_fine cells (for space-time plots; v NaN where empty);
      loop_q_in, loop_q_out (n,): SUMO's induction-loop counts per period at x = 0 and x = L, all
        lanes (veh/s; with config.loops, the default);
      summary: scalar figures (see ``summarize``) plus complete (bool), error (None or
        "Type: message"), periods_done, periods_planned; meta: config, seed, controller, T_done,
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
    plant = SumoPlant(config, work_dir=out_dir)
    t_wall = time.perf_counter()
    ctrl_time = 0.0
    ms = []
    failure: BaseException | None = None
    t_loop = None
    try:
        controller.reset()
        plant.reset(seed)  # failures here propagate as they are (nothing measured yet)
        t_loop = time.perf_counter()
        ms.append(plant.measure())
        for _ in range(n):
            c0 = time.perf_counter()
            q = controller.command(plant.t, ms[-1])
            ctrl_time += time.perf_counter() - c0
            if isinstance(q, dict):  # named actuators (models.two_sided): the inlet is the VSL zone
                plant.step(float(q["outlet"]), dt, q_in=None if q.get("inlet") is None else float(q["inlet"]))
            else:
                plant.step(float(q), dt)
            ms.append(plant.measure())
    except (Exception, KeyboardInterrupt) as e:
        if t_loop is None:  # before control started
            plant.close()
            raise
        failure = e
    t_end = time.perf_counter()
    try:
        # periods with both the step and the measurement after it completed
        n_done = min(len(plant.log.get("q_cmd", ())), len(ms) - 1)
        ms = ms[: n_done + 1]
        # integer vehicle indices for the fine fields (sorting strings costs more); names at the end
        traj = plant.trajectories(names=False) if hasattr(plant, "_traj") else None
        signal = plant.signal_log() if hasattr(plant, "_signal_log") else None
        log = {k: np.asarray(v, dtype=float) for k, v in plant.log.items()}
    finally:
        plant.close()
    totals = plant.totals() if hasattr(plant, "_totals") else {}  # emissions are complete after close
    wall = time.perf_counter() - t_wall
    T_done = n_done * dt
    if failure is not None and traj is not None:
        keep = traj["t"] <= T_done + 1e-9  # samples of the interrupted period are dropped
        traj = {k: v[keep] for k, v in traj.items()}
    fine = _plant_fine_fields(plant, traj, T_done if failure is not None else T, dt_fine, failure is not None)
    nx = plant.x.size
    per = ("q_cmd", "rate_cmd", "q_out", "q_in", "q_bottleneck", "ramp_flow", "ramp_queue", "main_pending",
           "override_share", "q_in_cmd", "v_limit", "rho_zone")
    out = {
        "t": np.array([m.t for m in ms]),
        "x": plant.x.copy(),
        "rho": np.stack([m.rho for m in ms]) if ms else np.zeros((0, nx)),
        "v": np.stack([m.v for m in ms]) if ms else np.zeros((0, nx)),
        "q": np.stack([m.q for m in ms]) if ms else np.zeros((0, nx)),
        **{k: log.get(k, np.zeros(0))[:n_done] for k in per},
        "t_fine": fine.t_centres,
        "rho_fine": fine.density,
        "v_fine": fine.speed,
        "q_fine": fine.flow,
    }
    if signal is not None:  # the meter's signal over the whole run (SUMO time), e.g. to replay it in SUMO alone
        out["signal_t"], out["signal_state"] = signal
    loops = plant.loop_data
    if loops is not None:
        out["loop_q_in"] = loops.per_period("in", plant._t0, dt, n_done) / dt
        out["loop_q_out"] = loops.per_period("out", plant._t0, dt, n_done) / dt
        if config.vehicles == "sensed":  # the sensed vehicles do not reach the count point: SUMO's loops there
            out["q_bottleneck"] = loops.per_period("bn", plant._t0, dt, n_done) / dt
    out["summary"] = summarize(out, totals, config, T_done)
    out["summary"]["complete"] = failure is None
    out["summary"]["error"] = None if failure is None else f"{type(failure).__name__}: {failure}"
    out["summary"]["periods_done"] = n_done
    out["summary"]["periods_planned"] = n
    t_setup = plant.timings.get("setup_s", math.nan)
    t_warm = plant.timings.get("warmup_s", math.nan)
    loop_s = t_end - t_loop
    out["meta"] = {
        "config": config.to_dict(),
        "seed": int(seed),
        "controller": getattr(controller, "name", type(controller).__name__),
        "T": T,
        "dt": dt,
        "T_done": T_done,
        "timings": {
            "wall_s": wall, "controller_s": ctrl_time, "per_step_controller_s": ctrl_time / max(n_done, 1),
            "setup_s": t_setup, "warmup_s": t_warm, "control_loop_s": loop_s,
            # real-time factors: simulated s per wall s, of the controlled run alone and with the warm-up
            "rtf": T_done / loop_s if loop_s > 0 else math.nan,
            "rtf_with_warmup": (config.warmup + T_done) / (t_warm + loop_s) if t_warm + loop_s > 0 else math.nan,
            "rtf_wall": (config.warmup + T_done) / wall if wall > 0 else math.nan,
        },
    }
    if failure is not None:
        out["meta"]["error_traceback"] = "".join(traceback.format_exception(failure))
    if keep_trajectories and traj is not None:
        out["trajectories"] = {**traj, "vehicle_id": plant.vehicle_names(traj["vehicle_id"])}
    if out_dir is not None:
        save_result(out, Path(out_dir))
    if failure is not None:
        if isinstance(failure, KeyboardInterrupt):
            raise failure
        if on_error == "raise":
            where = f"; partial result saved in {out_dir}" if out_dir is not None else ""
            raise SumoRunError(
                f"SUMO run failed after {n_done} of {n} control periods (t = {T_done:g} s): "
                f"{out['summary']['error']}{where}", out) from failure
    return out


def _loop_period(warmup: float, dt: float, h: float) -> float:
    """Largest whole number of SUMO steps h dividing both the warm-up and the control period."""
    a, b = int(round(warmup / h)), int(round(dt / h))
    return math.gcd(a, b) * h if b > 0 else dt


def summarize(out: dict, totals: dict, config: SumoPlantConfig, T: float) -> dict:
    """Scalar figures of a run (SI units, plus veh/h and km/h copies where useful).

    speed_var: variance (m^2/s^2) of the fine Edie speed field over the segment and the run;
    v_min, v_mean: its minimum and mean (m/s); waves_per_cell, wave_amplitude(_kmh), slow_share (share
    of time below 20 km/h) and their inlet_* copies on the first 200 m: ``wave_metrics`` of the fine field;
    ttt_seg_veh_h: total time spent on the segment (veh h); ttt_net_veh_h: in the whole network,
    including vehicles waiting for insertion; ttt_upstream_veh_h: upstream of x = 0 (the buffer and the
    VSL zone) plus the mainline vehicles waiting for insertion, what a VSL costs upstream; VSL zone
    (``_vsl_summary``): v_limit_mean_kmh, v_limit_min_kmh, vsl_changes, vsl_active_share,
    inlet_bias_veh_h, inlet_rms_veh_h; throughput_veh_h: mean achieved outflow at x = L;
    arrived: vehicles that left the network; teleports, collisions: SUMO's counts; hard_braking /
    emergency_braking: events of a vehicle decelerating beyond its vType's decel / at its
    emergencyDecel (emergency_braking_ramp: those of ramp vehicles; emergency_braking_meter: those of
    ramp vehicles before the meter's stop line), emergency_stops: SUMO's count;
    fuel_*_g, co2_*_g: SUMO's HBEFA4 fuel and CO2 (g) on
    the segment and the network; ramp_queue_mean/max (veh); tracking: ``tracking_error`` of the
    achieved outflow per period; tracking_total: the same on the whole-run mean; saturated_share:
    share of periods where C - q_cmd fell outside [r_min, r_max]; override_share: share of SUMO steps
    with the spill-back limit (``MeterParams.queue_max``) holding the meter at r_max; with induction loops:
    loop_count_in / loop_count_out (SUMO's e1 counts over the run at x = 0 / x = L, all lanes),
    count_in / count_out (the plant's crossing counts there), loop_period (s).
    """
    v = out["v_fine"]
    finite = v[np.isfinite(v)]
    waves = wave_metrics(v, out["x"])
    m = config.meter
    raw = m.capacity - out["q_cmd"]
    sat = (raw < m.r_min - 1e-12) | (raw > m.r_max + 1e-12)
    totals = {k: totals.get(k, 0) for k in ("tts_seg", "tts_net", "tts_up", "fuel_seg", "fuel_net", "co2_seg",
                                             "co2_net", "arrived", "teleports", "collisions", "hard_braking",
                                             "emergency_braking", "emergency_braking_ramp", "emergency_braking_meter",
                                             "emergency_stops")}

    def mean(a):
        return float(np.mean(a)) if np.size(a) else math.nan

    def amax(a):
        return float(np.max(a)) if np.size(a) else math.nan

    extra = {}
    if "loop_q_in" in out:
        extra = {"loop_count_in": int(round(np.sum(out["loop_q_in"]) * _period(out))),
                 "loop_count_out": int(round(np.sum(out["loop_q_out"]) * _period(out))),
                 "count_in": int(round(np.sum(out["q_in"]) * _period(out))),
                 "count_out": int(round(np.sum(out["q_out"]) * _period(out))),
                 "loop_period": float(config.loop_period or 0.0)}
    return {**extra,
        "speed_var": float(np.var(finite)) if finite.size else math.nan,
        "v_min": float(finite.min()) if finite.size else math.nan,
        "v_mean": float(finite.mean()) if finite.size else math.nan,
        "v_mean_kmh": float(finite.mean() * 3.6) if finite.size else math.nan,
        **{k: waves[k] for k in ("waves_per_cell", "wave_amplitude", "wave_amplitude_kmh", "slow_share",
                                 "inlet_speed_std", "inlet_waves_per_cell", "inlet_wave_amplitude",
                                 "inlet_wave_amplitude_kmh", "inlet_slow_share", "inlet_length_m")},
        "ttt_seg_veh_h": totals["tts_seg"] / 3600.0,
        "ttt_net_veh_h": totals["tts_net"] / 3600.0,
        "ttt_upstream_veh_h": totals["tts_up"] / 3600.0,
        **_vsl_summary(out, config.network.speed_mainline),
        "throughput_veh_h": mean(out["q_out"]) * 3600.0,
        "ramp_flow_veh_h": mean(out["ramp_flow"]) * 3600.0,
        "bottleneck_veh_h": mean(out["q_bottleneck"]) * 3600.0,
        "arrived": int(totals["arrived"]),
        "teleports": int(totals["teleports"]),
        "collisions": int(totals["collisions"]),
        "hard_braking": _count(totals.get("hard_braking", 0)),
        "emergency_braking": _count(totals.get("emergency_braking", 0)),
        "emergency_braking_ramp": _count(totals.get("emergency_braking_ramp", 0)),
        "emergency_braking_meter": _count(totals.get("emergency_braking_meter", 0)),
        "emergency_stops": int(totals.get("emergency_stops", 0)),
        "fuel_seg_g": totals["fuel_seg"] / 1000.0,
        "fuel_net_g": totals["fuel_net"] / 1000.0,
        "co2_seg_g": totals["co2_seg"] / 1000.0,
        "co2_net_g": totals["co2_net"] / 1000.0,
        "ramp_queue_mean": mean(out["ramp_queue"]),
        "ramp_queue_max": amax(out["ramp_queue"]),
        "tracking": tracking_error(out["q_cmd"], out["q_out"]),
        "tracking_total": {"bias": mean(out["q_out"]) - mean(out["q_cmd"])},
        "saturated_share": mean(sat),
        "override_share": mean(out["override_share"]) if "override_share" in out else math.nan,
        "T": T,
    }


def _vsl_summary(out: dict, road: float) -> dict:
    """The VSL zone's figures: mean and lowest speed limit in force (km/h), number of changes, share of
    periods below the road's own limit, the inflow at x = 0 against the command (bias and RMS, veh/h, on
    the periods with a command); NaN without a zone (or without an inlet command). road: the zone's own
    limit (m/s), in force before the first command."""
    v = np.asarray(out.get("v_limit", ()), dtype=float)
    qc = np.asarray(out.get("q_in_cmd", ()), dtype=float)
    nan = math.nan
    if not v.size or not np.isfinite(v).any():
        return {"v_limit_mean_kmh": nan, "v_limit_min_kmh": nan, "vsl_changes": nan, "vsl_active_share": nan,
                "inlet_bias_veh_h": nan, "inlet_rms_veh_h": nan}
    fin = np.isfinite(qc)
    err = (np.asarray(out["q_in"], dtype=float)[fin] - qc[fin]) * 3600.0
    return {"v_limit_mean_kmh": float(np.nanmean(v)) * 3.6, "v_limit_min_kmh": float(np.nanmin(v)) * 3.6,
            "vsl_changes": int(np.count_nonzero(np.diff(np.r_[road, v]) != 0)),
            "vsl_active_share": float(np.mean(v < road - 1e-9)),
            "inlet_bias_veh_h": float(err.mean()) if err.size else nan,
            "inlet_rms_veh_h": float(np.sqrt(np.mean(err**2))) if err.size else nan}


def _count(value) -> int | float:
    """An event count as an int; NaN (not observed, e.g. braking in the sensed mode) stays NaN."""
    return int(value) if math.isfinite(value) else math.nan


def _period(out: dict) -> float:
    """Control period (s) of a result, from its measurement times (0 if fewer than two)."""
    t = out["t"]
    return float(t[1] - t[0]) if t.size > 1 else 0.0


def save_result(out: dict, folder: Path) -> tuple[Path, Path]:
    """Write folder/sumo_result.npz (arrays) and folder/sumo_result.json (summary + meta)."""
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {k: v for k, v in out.items() if isinstance(v, np.ndarray)}
    if "trajectories" in out:
        tr = out["trajectories"]
        arrays.update({f"traj_{k}": (np.asarray(v, dtype=str) if k == "vehicle_id" else v) for k, v in tr.items()})
    npz = folder / "sumo_result.npz"
    np.savez_compressed(npz, **arrays)
    js = folder / "sumo_result.json"
    s = out["summary"]
    js.write_text(json.dumps({"format_version": 1, "complete": s.get("complete", True), "error": s.get("error"),
                              "summary": s, "meta": out["meta"]}, indent=2, default=float))
    return npz, js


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
    from sumo_net.demand import DemandProfile

    config = config or SumoPlantConfig()
    demand = replace(config.demand, mainline=DemandProfile.constant(mainline_demand),
                     ramp=DemandProfile.constant(0.0))
    cfg = replace(config, demand=demand, warmup=warmup)
    out = run_sumo(cfg, ConstantOutflow(0.0, name="capacity"), T=T, dt=60.0, seed=seed)
    qb = out["q_bottleneck"]
    v_end = out["v"][1:, -4:]
    return {
        "capacity": float(qb.mean()),
        "capacity_veh_h": float(qb.mean() * 3600.0),
        "stderr": float(qb.std(ddof=1) / np.sqrt(qb.size)) if qb.size > 1 else math.nan,
        "queued": bool(np.nanmean(v_end) < 15.0),
        "seed": seed,
        "T": T,
    }


def _run_in_child(kwargs: dict) -> dict:
    c = kwargs["controller"]
    if not hasattr(c, "command") and callable(c):
        kwargs = dict(kwargs, controller=c())
    return run_sumo(**kwargs)


def run_sumo_isolated(config: SumoPlantConfig, controller, T: float, dt: float, seed: int = 0,
                      out_dir: str | Path | None = None, **kw) -> dict:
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
    import argparse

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
            from calibration.calibrate import load_calibration
            from models.control import Backstepping
            from models.fd import DesignModel, Equilibrium

            from .scenarios import scenario_calibration

            fd, rho_star, d = load_calibration(scenario_calibration("sumo-strong-waves"))  # = SumoPlantConfig()
            eq = d["equilibrium"]
            ctrl = Backstepping(DesignModel(Equilibrium(fd, rho_star), tau=eq["tau"], L=eq["L"]))
        out = run_sumo(SumoPlantConfig(), ctrl, T=a.T, dt=a.dt, seed=a.seed, out_dir=a.out)
        res = {**out["summary"], "timings": out["meta"]["timings"], "controller": out["meta"]["controller"],
               "q_cmd_min": float(out["q_cmd"].min()), "q_cmd_max": float(out["q_cmd"].max())}
    print(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
