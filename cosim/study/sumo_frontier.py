"""`cosim sumo-frontier`: the paired protocol (fixed-rate meter against one controller, N seeds) over
a small grid of plant and controller knobs given as data.

The grid is a TOML or JSON file with a ``grid`` table of lists, e.g.

    [grid]
    r_max_veh_h = [720, 900]   # the meter's maximum rate (veh/h)
    dt_s = [30]                # control period = Edie window (s)
    cc2_m = [6, 8]             # W99 following variation of cars and trucks (m)

Every point of the product runs ``cosim.study.sumo_compare.compare`` with ["open-loop", controller] on the
same seeds, in OUT/<point tag>/ (finished cases are reused by a rerun). The table has, per point, the
paired differences of the speed std, the waves per cell, the inlet speed std, the TTT of the network
(ramp queue included) and the throughput against the fixed-rate meter of the same point.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace
from pathlib import Path

# knob -> (lowest, highest, meaning); SI conversions in point_overrides
KNOBS = {
    "r_max_veh_h": (180.0, 1800.0, "the meter's maximum rate (veh/h; 1800 = one car per 2 s min_red)"),
    "dt_s": (5.0, 120.0, "control period (s; the Edie window too unless window_s is given)"),
    "window_s": (5.0, 300.0, "Edie sensing window (s), sliding when longer than the control period"),
    "cc2_m": (0.5, 30.0, "W99 following variation cc2 of cars and trucks (m)"),
}
FRONTIER_METRICS = ("speed_std", "waves_per_cell", "inlet_speed_std", "ttt_net_veh_h", "throughput_veh_h")


def load_grid(path: str | Path) -> dict[str, list[float]]:
    """{knob: values} from a TOML or JSON file with a ``grid`` table; one-line errors naming the key."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"--grid {path}: no such file")
    try:
        if p.suffix == ".json":
            data = json.loads(p.read_text())
        else:
            import tomllib  # noqa: PLC0415

            data = tomllib.loads(p.read_text())
    except (ValueError, UnicodeDecodeError) as e:  # tomllib.TOMLDecodeError and JSONDecodeError are ValueErrors
        raise ValueError(f"--grid {path}: not valid {'JSON' if p.suffix == '.json' else 'TOML'} ({e})") from None
    grid = data.get("grid") if isinstance(data, dict) else None
    if not isinstance(grid, dict) or not grid:
        raise ValueError(f"--grid {path}: needs a non-empty 'grid' table of lists ({', '.join(KNOBS)})")
    out = {}
    for k, vals in grid.items():
        if k not in KNOBS:
            raise ValueError(f"--grid {path}: unknown knob grid.{k}; allowed: {', '.join(KNOBS)}")
        lo, hi, what = KNOBS[k]
        vals = vals if isinstance(vals, list) else [vals]
        if not vals or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
            raise ValueError(f"--grid {path}: grid.{k} must be a non-empty list of numbers ({what})")
        for v in vals:
            if not (math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"--grid {path}: grid.{k} = {v!r} is outside [{lo:g}, {hi:g}] ({what})")
        if len(set(vals)) != len(vals):
            raise ValueError(f"--grid {path}: grid.{k} lists a value twice")
        out[k] = [float(v) for v in vals]
    return out


def grid_points(grid: dict[str, list[float]]) -> list[dict[str, float]]:
    keys = list(grid)
    return [dict(zip(keys, vals)) for vals in itertools.product(*(grid[k] for k in keys))]


def point_tag(point: dict[str, float]) -> str:
    return "_".join(f"{k}{v:g}" for k, v in point.items())


def point_overrides(point: dict[str, float]) -> tuple[dict, float]:
    """(SumoPlantConfig overrides, control period dt in s) of a grid point."""


    plant = {}
    if "window_s" in point:
        from cosim.sumo.plant import SensingParams  # noqa: PLC0415

        plant["sensing"] = replace(SensingParams(), window=point["window_s"])
    if "r_max_veh_h" in point:  # relative to the scenario's own meter and vehicle types (sumo_compare.plant_config)
        plant["meter_fields"] = {"r_max": point["r_max_veh_h"] / 3600.0}
    if "cc2_m" in point:
        plant["cc2"] = point["cc2_m"]
    from cosim.study.sumo_compare import DEFAULT_DT  # noqa: PLC0415

    return plant, float(point.get("dt_s", DEFAULT_DT))


def frontier(controller: str, grid: dict[str, list[float]], seeds: list[int], out: str | Path,
             T: float | None = None, workers: int = 2, scheduler: str | None = None,
             calibration: str | None = None, progress: bool = True) -> dict:
    """Run the paired protocol at every grid point; returns {points: [...], ...} and writes
    OUT/frontier.json and OUT/frontier.md (also after a Ctrl-C, with the points finished so far)."""
    from cosim.study.sumo_compare import BASELINE, compare  # noqa: PLC0415

    if controller == BASELINE:
        raise ValueError(f"--controller must differ from the baseline {BASELINE}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = grid_points(grid)
    if T is not None:
        for pt in points:
            dt = point_overrides(pt)[1]
            if abs(round(T / dt) * dt - T) > 1e-6:
                raise ValueError(f"--duration {T:g} s is not a whole number of control periods dt_s = {dt:g} s")
    rows = []
    rep = {"controller": controller, "baseline": BASELINE, "seeds": seeds, "grid": grid, "points": rows,
           "interrupted": False}
    for pt in points:
        plant, dt = point_overrides(pt)
        r = compare([BASELINE, controller], seeds, out / point_tag(pt), T=T, dt=dt, workers=workers,
                    calibration=calibration, progress=progress, scheduler=scheduler, plant=plant)
        paired = r["paired"].get(controller, {})
        rows.append({"point": pt, "T_s": r["T_s"], "dt_s": dt, "paired_seeds": r["paired_seeds"],
                     "errors": r["errors"], "paired": {k: paired[k] for k in FRONTIER_METRICS if k in paired}})
        if r["interrupted"]:
            rep["interrupted"] = True
            break
    (out / "frontier.json").write_text(json.dumps(rep, indent=1, default=float))
    (out / "frontier.md").write_text(format_frontier(rep) + "\n")
    return rep


def format_frontier(rep: dict) -> str:
    from cosim.study.paired import PAIRED_METRICS, fmt_cell  # noqa: PLC0415

    knobs = list(rep["grid"])
    head = (f"Paired differences of {rep['controller']} against the fixed-rate meter ({rep['baseline']}) at each "
            f"grid point, % of the fixed-rate value, mean over the common seeds with the 95 % t interval "
            f"(n.s.: the interval holds 0).")
    cols = knobs + ["T (s)", "seeds"] + [PAIRED_METRICS[k] for k in FRONTIER_METRICS]
    lines = [head, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rep["points"]:
        cells = [f"{r['point'][k]:g}" for k in knobs] + [f"{r['T_s']:g}", str(len(r["paired_seeds"]))]
        cells += [fmt_cell(r["paired"][k]) if k in r["paired"] else "-" for k in FRONTIER_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
