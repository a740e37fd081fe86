"""SUMO's cell detectors against the project's Edie implementation on the same run (issue 10, part 4).

    PYTHONPATH=. .venv/bin/python bench/detector_sensing.py [--T 900] [--seed 1] [--controller backstepping]
        [--scenario NAME] [--json]

One closed loop on the scenario (default: the default scenario, exact backstepping, seed 1) with
``SensingParams.source = "both"``: the controller sees the fields of the plant's trajectory samples
(``calibration.edie``, the default sensing, unchanged), and SUMO's lane-area detectors per cell
(``cosim.sumo.detector_sensing``) aggregate the same cells beside them. Reported: the relative
difference of density, flow and speed per cell and measurement (mean and max over cells with
vehicles), the same for the 10 s fine fields, the crossing counts at x = 0 and x = L per control
period (the plant's against the front loops), and the segment's time spent. Then the same seed
without any detector (``source = "trajectories"``): the signal log, SUMO's trip info and its summary
output must be identical (the detectors do not touch the vehicles).
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.edie import edie_fields
from cosim.study.sumo_compare import build_controller, design_scenario, plant_config
from cosim.sumo.plant import FINE_DT, SumoPlant
from cosim.sumo.runner import run_sumo_isolated
from cosim.sumo.scenarios import DEFAULT_SCENARIO


def _rel(a: np.ndarray, b: np.ndarray, floor: float) -> dict:
    """Relative difference |a - b| / |b| over the entries with |b| > floor: mean, max, entries."""
    a, b = np.asarray(a, float).ravel(), np.asarray(b, float).ravel()
    m = np.isfinite(a) & np.isfinite(b) & (np.abs(b) > floor)
    r = np.abs(a[m] - b[m]) / np.abs(b[m])
    return {"mean": float(r.mean()) if r.size else math.nan, "max": float(r.max()) if r.size else math.nan,
            "n": int(r.size)}


def run_both(config, controller, T: float, dt: float, seed: int, work_dir: Path) -> dict:
    """One closed loop with the trajectory sensing feeding the controller and the cell detectors beside
    it; the per-measurement totals of both, the fine fields of both, counts and SUMO's outputs."""
    cfg = replace(config, sensing=replace(config.sensing, source="both"), loop_period=math.gcd(
        int(round(config.warmup / config.step_length)), int(round(dt / config.step_length))) * config.step_length)
    cfg = replace(cfg, demand=replace(cfg.demand, horizon=cfg.warmup + T + 60.0))
    plant = SumoPlant(cfg, work_dir=work_dir)
    controller.reset()
    plant.reset(seed)
    ms = [plant.measure()]
    for _ in range(int(round(T / dt))):
        q = controller.command(plant.t, ms[-1])
        plant.step(float(q["outlet"] if isinstance(q, dict) else q), dt)
        ms.append(plant.measure())
    traj = plant.trajectories(names=False)
    signal = plant.signal_log()
    log = {k: np.asarray(v, float) for k, v in plant.log.items()}
    tts_plant = plant.totals()["tts_seg"]
    plant.close()
    det = plant.detector_measurements
    w = [dt] * len(ms)
    w[0] = cfg.sensing.window or 60.0
    dx = cfg.sensing.dx
    rho_t = np.stack([m.rho for m in ms])
    q_t = np.stack([m.q for m in ms])
    tts_d = np.stack([d[1] for d in det])
    ttd_d = np.stack([d[2] for d in det])
    area = np.asarray(w)[:, None] * dx
    rho_d, q_d = tts_d / area, ttd_d / area
    with np.errstate(invalid="ignore", divide="ignore"):
        v_t = np.where(rho_t > 0, q_t / rho_t, np.nan)
        v_d = np.where(tts_d > 0, ttd_d / tts_d, np.nan)
    fine_t = edie_fields(traj["vehicle_id"], traj["t"], traj["x"], plant.x_edges,
                         np.linspace(0.0, T, int(round(T / FINE_DT)) + 1))
    fine_d = plant.detector_grid(T, FINE_DT)
    tts_det = float(fine_d.tts.sum())
    return {"rho": (rho_d, rho_t), "q": (q_d, q_t), "v": (v_d, v_t), "fine": (fine_d, fine_t),
            "q_in": (log["q_in_det"], log["q_in"]), "q_out": (log["q_out_det"], log["q_out"]), "dt": dt,
            "tts_seg": (tts_det, tts_plant), "signal": signal, "x": plant.x}


def sumo_outputs(work_dir: Path) -> dict:
    """SUMO's trip info (every vehicle's attributes) and summary output (every step), parsed."""
    import xml.etree.ElementTree as ET

    trips = sorted(tuple(sorted(e.attrib.items())) for e in ET.parse(work_dir / "output" / "tripinfo.xml").getroot()
                   .iter("tripinfo"))
    steps = [tuple(sorted(e.attrib.items())) for e in ET.parse(work_dir / "output" / "summary.xml").getroot().iter("step")]
    return {"tripinfo": trips, "summary": steps}


def same_outputs(a, b, tol: float = 0.0051) -> bool:
    """Parsed SUMO output rows equal: the same attributes, strings equal, numbers within tol (the
    detector modes write SUMO's outputs at --precision 6, the plain run at 2 decimals)."""
    if len(a) != len(b):
        return False
    for ra, rb in zip(a, b):
        if [k for k, _ in ra] != [k for k, _ in rb]:
            return False
        for (_, va), (_, vb) in zip(ra, rb):
            try:
                if abs(float(va) - float(vb)) > tol:
                    return False
            except ValueError:
                if va != vb:
                    return False
    return True


def measure(T: float = 900.0, seed: int = 1, controller: str = "backstepping", scenario: str | None = None) -> dict:
    config = plant_config(scenario)
    design = design_scenario(None, scenario)
    dt = 30.0
    with tempfile.TemporaryDirectory(prefix="det_sensing_") as d:
        both_dir, plain_dir = Path(d) / "both", Path(d) / "plain"
        ctrl = build_controller(controller, design, config, scenario or DEFAULT_SCENARIO)
        r = run_both(config, ctrl, T, dt, seed, both_dir)
        # the same seed without detectors (a fresh process: libsumo holds one simulation per process)
        plain = run_sumo_isolated(config, build_controller(controller, design, config, scenario or DEFAULT_SCENARIO),
                                  T=T, dt=dt, seed=seed, out_dir=plain_dir)
        out_both, out_plain = sumo_outputs(both_dir), sumo_outputs(plain_dir)
    sig_b, sig_p = r["signal"], (plain.extras["signal_t"], plain.extras["signal_state"])
    floor_rho = 1e-6
    rho_d, rho_t = r["rho"]
    q_d, q_t = r["q"]
    v_d, v_t = r["v"]
    fd, ft = r["fine"]
    # the interior cells: without the first (the plant's samples also place the 0.1 m junction lane before
    # x = 0 into it) and the last (queued at the merge; see docs/sumo.md)
    inner = slice(1, -1)
    rep = {
        "T_s": T, "seed": seed, "controller": controller, "scenario": scenario or DEFAULT_SCENARIO,
        "measurements": int(rho_t.shape[0]), "cells": int(rho_t.shape[1]),
        "density": _rel(rho_d, rho_t, floor_rho), "flow": _rel(q_d, q_t, 1e-6), "speed": _rel(v_d, v_t, 1e-3),
        "density_interior": _rel(rho_d[:, inner], rho_t[:, inner], floor_rho),
        "flow_interior": _rel(q_d[:, inner], q_t[:, inner], 1e-6),
        "speed_interior": _rel(v_d[:, inner], v_t[:, inner], 1e-3),
        "density_first_cell": _rel(rho_d[:, 0], rho_t[:, 0], floor_rho),
        "density_last_cell": _rel(rho_d[:, -1], rho_t[:, -1], floor_rho),
        "speed_last_cell": _rel(v_d[:, -1], v_t[:, -1], 1e-3),
        "density_abs_max_veh_km": float(np.nanmax(np.abs(rho_d - rho_t)) * 1000.0),
        "fine_density": _rel(fd.density, ft.density, floor_rho), "fine_flow": _rel(fd.flow, ft.flow, 1e-6),
        "fine_speed": _rel(fd.speed, ft.speed, 1e-3),
        # the runner's fine fields from trajectories recorded on [0, L] from control start on lose the pieces crossing x = 0
        # and x = L; the interior cells compare like the measurements
        "fine_density_interior": _rel(fd.density[1:, inner], ft.density[1:, inner], floor_rho),
        "fine_flow_interior": _rel(fd.flow[1:, inner], ft.flow[1:, inner], 1e-6),
        "fine_speed_interior": _rel(fd.speed[1:, inner], ft.speed[1:, inner], 1e-3),
        "q_in_count_diff_per_period": [int(round(x)) for x in (r["q_in"][0] - r["q_in"][1]) * dt],
        "q_out_count_diff_per_period": [int(round(x)) for x in (r["q_out"][0] - r["q_out"][1]) * dt],
        "count_in": [int(round(r["q_in"][0].sum() * dt)), int(round(r["q_in"][1].sum() * dt))],
        "count_out": [int(round(r["q_out"][0].sum() * dt)), int(round(r["q_out"][1].sum() * dt))],
        "tts_seg_detectors_plant_veh_s": list(r["tts_seg"]),
        "same_signal_without_detectors": bool(np.array_equal(sig_b[0], sig_p[0]) and np.array_equal(sig_b[1], sig_p[1])),
        "same_tripinfo_without_detectors": same_outputs(out_both["tripinfo"], out_plain["tripinfo"]),
        "same_summary_without_detectors": same_outputs(out_both["summary"], out_plain["summary"]),
        "vehicles_in_tripinfo": len(out_plain["tripinfo"]),
    }
    return rep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/detector_sensing.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--T", type=float, default=900.0, help="controlled time after the warm-up (s, default 900)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--controller", default="backstepping")
    ap.add_argument("--scenario", default=None, help="SUMO scenario (default: the default scenario)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rep = measure(a.T, a.seed, a.controller, a.scenario)
    print(json.dumps(rep, indent=None if a.json else 1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
