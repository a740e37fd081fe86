"""`cosim sumo-frontier`: the paired protocol (fixed-rate meter against one controller, N seeds) over
a small grid of plant and controller knobs given as data.

The grid is a TOML or JSON file with a ``grid`` table of lists, e.g.

    [grid]
    r_max_veh_h = [720, 900]   # the meter's maximum rate (veh/h)
    dt_s = [30]                # control period = Edie window (s)
    cc2_m = [6, 8]             # W99 following variation of cars and trucks (m)
    vsl_min_kmh = [30, 50]     # the lowest limit the speed-limit zones may show (km/h)
    gantry_spacing_m = [250, 500]  # gantries every s m along the segment (scenarios with gantries)
    ramp_demand_veh_h = [288, 540]  # constant ramp demand (veh/h), the fixed rate the same

A ramp demand changes the operating point: the fixed-rate meter then releases the demand (r = d, so
q_out = C - d and a queue stands behind it), and the controllers' design model is the calibration of
the segment on that open loop (``cosim sumo-calibrate`` on the scenario with this demand and rate, made
once per demand level in OUT/design/ and reused), so q* = C - d. The other knobs change the plant (or
the loop) only; the design model stays the one of the point's demand (or the scenario's own).

Every point of the product runs ``cosim.study.sumo_compare.compare`` with ["open-loop", controller] on the
same seeds, in OUT/<point tag>/ (finished cases are reused by a rerun; points that differ only in knobs
the fixed-rate baseline does not read, ``BASELINE_BLIND``, share its runs). The table has, per point, the
paired differences of the speed std, the waves per cell, the band speed std (30-300 s), the inlet speed
std, the TTT of the network (ramp queue included) and the throughput against the fixed-rate meter of the
same point, with the tails (seeds made worse, the worst seed) of the lower-is-better ones; the report
names its seed set (``cosim.study.seed_sets``).
"""

from __future__ import annotations

import itertools
import json
import math
import shutil
from dataclasses import replace
from pathlib import Path

from cosim.study.cluster import out_lock
from cosim.study.paired import PAIRED_METRICS, fmt_cell, fmt_tail
from cosim.study.seed_sets import seed_set_name
from cosim.study.sumo_compare import BASELINE, DEFAULT_DT, compare, plant_config, plant_digest, run_overrides
from cosim.sumo.calibrate_segment import calibrate_segment
from cosim.sumo.config import SensingParams
from cosim.sumo.scenarios import DEFAULT_SCENARIO, scenario_name
from models.jsonio import write_json

# knob -> (lowest, highest, meaning); SI conversions in point_overrides
KNOBS = {
    "r_max_veh_h": (180.0, 1800.0, "the meter's maximum rate (veh/h; 1800 = one car per 2 s min_red)"),
    "dt_s": (5.0, 120.0, "control period (s; the Edie window too unless window_s is given)"),
    "window_s": (5.0, 300.0, "Edie sensing window (s), sliding when longer than the control period"),
    "cc2_m": (0.5, 30.0, "W99 following variation cc2 of cars and trucks (m)"),
    "vsl_min_kmh": (10.0, 100.0, "the lowest speed limit a speed-limit zone may show (km/h; scenarios with "
                                 "zones): the speed limits' authority"),
    "gantry_spacing_m": (100.0, 2000.0, "spacing of the speed-limit gantries inside the segment (m; scenarios "
                                        "with gantries): at s, 2 s, ... before x = L, each zone the scenario's"),
    "ramp_demand_veh_h": (36.0, 1800.0, "constant ramp demand (veh/h); the fixed-rate meter releases the same "
                                        "rate and the design model is calibrated there"),
}
# Knobs the fixed-rate baseline does not read (it commands no speed limit): points that differ only in them
# share the baseline's runs (``share_baseline``; the open-loop summaries at 30 and 50 km/h are identical).
BASELINE_BLIND = ("vsl_min_kmh",)
FRONTIER_METRICS = ("speed_std", "waves_per_cell", "band_speed_std_kmh", "slow_share", "inlet_speed_std",
                    "downstream_speed_std", "downstream_band_speed_std_kmh", "ttt_net_veh_h", "throughput_veh_h")
# what each controller did at a point, means over the paired seeds: (case-summary key, label, scale)
LOOP_MEANS = (("speed_std", "speed std (km/h)", 3.6), ("waves_per_cell", "waves/cell", 1.0),
              ("ramp_flow_veh_h", "ramp flow (veh/h)", 1.0), ("ramp_queue_mean", "ramp queue mean (veh)", 1.0),
              ("ramp_queue_max", "ramp queue max (veh)", 1.0), ("tracking_rms_veh_h", "outflow - command RMS (veh/h)", 1.0),
              ("saturated_share", "meter saturated share", 1.0))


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


def demand_overrides(point: dict[str, float], scenario: str | None = None) -> dict:
    """The plant overrides of the point's ramp demand ({} without one): the constant ramp demand d and
    the fixed-rate meter at r = d, i.e. the warm-up (and open-loop) command q_out = C - d (C: the
    scenario's meter capacity; default scenario when None). Refuses (one line) a demand outside the
    meter's range [r_min, r_max] at this point, where no fixed rate equals it."""
    if "ramp_demand_veh_h" not in point:
        return {}
    meter = plant_config(scenario).meter
    r_max = point.get("r_max_veh_h", meter.r_max * 3600.0) / 3600.0
    d = point["ramp_demand_veh_h"] / 3600.0
    if not (meter.r_min - 1e-12 <= d <= r_max + 1e-12):
        raise ValueError(f"grid point {point_tag(point)}: ramp_demand_veh_h = {point['ramp_demand_veh_h']:g} is outside "
                         f"the meter's range [{meter.r_min * 3600:g}, {r_max * 3600:g}] veh/h (the fixed-rate meter "
                         "releases the demand)")
    return {"ramp_demand": d, "warmup_q_out": meter.capacity - d}


def point_overrides(point: dict[str, float], scenario: str | None = None) -> tuple[dict, float]:
    """(SumoPlantConfig overrides, control period dt in s) of a grid point on the scenario."""
    plant = dict(demand_overrides(point, scenario))
    if "window_s" in point:
        plant["sensing"] = replace(SensingParams(), window=point["window_s"])
    if "r_max_veh_h" in point:  # relative to the scenario's own meter and vehicle types (sumo_compare.plant_config)
        plant["meter_fields"] = {"r_max": point["r_max_veh_h"] / 3600.0}
    if "cc2_m" in point:
        plant["cc2"] = point["cc2_m"]
    if "vsl_min_kmh" in point:
        plant["vsl_fields"] = {"v_min": point["vsl_min_kmh"] / 3.6}
    if "gantry_spacing_m" in point:
        plant["network_fields"] = {"gantries": gantry_positions(point["gantry_spacing_m"], scenario)}
    return plant, float(point.get("dt_s", DEFAULT_DT))


def gantry_positions(spacing: float, scenario: str | None = None) -> list[float]:
    """Gantries every `spacing` m along the scenario's segment: s, 2 s, ... before x = L (one within 5 % of a
    spacing of L is at the end, where the meter is: left out). Refuses (one line) a scenario without
    gantries, whose design has no use for them."""
    network = plant_config(scenario).network
    if not network.has_gantries:
        raise ValueError(f"grid.gantry_spacing_m: scenario {scenario_name(scenario or DEFAULT_SCENARIO)} has no "
                         "gantries inside the segment; give one that has (e.g. sumo-ngsim-idm-gantries)")
    L = network.segment_length
    return [k * spacing for k in range(1, int(L // spacing) + 1) if k * spacing < L - 0.05 * spacing]


def design_calibration(point: dict[str, float], out: Path, progress: bool = True,
                       scenario: str | None = None) -> Path | None:
    """The design calibration of the point's ramp demand (None without one): OUT/design/<demand tag>
    _calibration.json, made by ``calibrate_segment`` (what ``cosim sumo-calibrate`` runs: seed 0, 1800 s
    after the warm-up) on the scenario with only the demand and the fixed rate changed, and reused when
    a file made on the same plant configuration (scenario, demand, meter, vehicle types: the whole
    ``SumoPlantConfig``) is there."""
    dem = demand_overrides(point, scenario)
    if not dem:
        return None
    config = plant_config(scenario, **dem)
    path = (out / "design" / f"ramp_demand_veh_h{point['ramp_demand_veh_h']:g}_calibration.json").resolve()
    if path.is_file():
        try:
            made_on = json.loads(path.read_text())["sumo"]["config"]
            if made_on == plant_digest(config):
                return path
        except (ValueError, KeyError, TypeError):
            pass  # unreadable: calibrate again
    if progress:
        print(f"design calibration for ramp demand {point['ramp_demand_veh_h']:g} veh/h -> {path}", flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    calibrate_segment(config, seed=0, T=1800.0, out=path)
    return path


def loop_means(point_dir: Path, names: list[str], seeds: list[int]) -> dict:
    """{controller: {key: mean over the seeds}} of LOOP_MEANS from the finished cases in point_dir/runs."""
    out = {}
    for n in names:
        vals: dict[str, list[float]] = {k: [] for k, _, _ in LOOP_MEANS}
        for sd in seeds:
            p = point_dir / "runs" / f"{n}_seed{sd}" / "case.json"
            if not p.is_file():
                continue
            c = json.loads(p.read_text())
            c["tracking_rms_veh_h"] = c.get("tracking", {}).get("rms_veh_h", math.nan)
            for k, _, scale in LOOP_MEANS:
                v = c.get(k)
                if isinstance(v, (int, float)) and math.isfinite(v):
                    vals[k].append(float(v) * scale)
        out[n] = {k: (sum(v) / len(v) if v else math.nan) for k, v in vals.items()}
    return out


def baseline_key(point: dict[str, float]) -> tuple:
    """What the baseline's runs at a point depend on: the point without the knobs it does not read."""
    return tuple((k, v) for k, v in point.items() if k not in BASELINE_BLIND)


def share_baseline(src: Path, dst: Path, seeds: list[int], src_plant: dict, dst_plant: dict) -> int:
    """Copy the finished baseline runs of the point folder ``src`` that ``dst`` lacks, those made on the
    plant ``src_plant`` (a ``plant_digest``), recorded with ``dst_plant``, the plant of ``dst`` (the same but
    for knobs the baseline does not read); returns how many."""
    n = 0
    for sd in seeds:
        a, b = src / "runs" / f"{BASELINE}_seed{sd}", dst / "runs" / f"{BASELINE}_seed{sd}"
        if b.exists() or not (a / "case.json").is_file():
            continue
        case = json.loads((a / "case.json").read_text())
        if case.get("plant_config") != src_plant:
            continue
        case.update(plant_config=dst_plant, shared_from=src.name)
        tmp = b.with_name(f".sharing-{b.name}")  # renamed into place once whole
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(a, tmp)
        write_json(tmp / "case.json", case, indent=1)
        tmp.rename(b)
        n += 1
    return n


def frontier(controller: str, grid: dict[str, list[float]], seeds: list[int], out: str | Path,
             T: float | None = None, workers: int = 2, scheduler: str | None = None,
             calibration: str | None = None, progress: bool = True, scenario: str | None = None,
             on_start=None) -> dict:
    """Run the paired protocol at every grid point; returns {points: [...], ...} and writes
    OUT/frontier.json and OUT/frontier.md (also after a Ctrl-C, with the points finished so far).
    on_start: called once the first point's inputs are accepted, before its runs (``compare``)."""
    if controller == BASELINE:
        raise ValueError(f"--controller must differ from the baseline {BASELINE}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    points = grid_points(grid)
    for pt in points:  # refuse a demand outside the meter's range, or gantries that do not fit, before any run
        plant_config(scenario, **point_overrides(pt, scenario)[0])
    if calibration is not None and "ramp_demand_veh_h" in grid:
        raise ValueError("--calibration: the grid varies ramp_demand_veh_h, whose design model is calibrated per "
                         "demand level; leave --calibration out")
    if T is not None:
        for pt in points:
            dt = point_overrides(pt, scenario)[1]
            if abs(round(T / dt) * dt - T) > 1e-6:
                raise ValueError(f"--duration {T:g} s is not a whole number of control periods dt_s = {dt:g} s")
    rows = []
    rep = {"scenario": scenario_name(scenario or DEFAULT_SCENARIO), "controller": controller, "baseline": BASELINE,
           "seeds": seeds, "seed_set": seed_set_name(seeds), "grid": grid, "points": rows, "interrupted": False}
    first: dict[tuple, tuple] = {}  # baseline_key -> (folder, plant digest) of the point the others share from
    for pt in points:
        plant, dt = point_overrides(pt, scenario)
        cal = design_calibration(pt, out, progress, scenario)
        digest = plant_digest(plant_config(scenario, **run_overrides(plant)))
        src, src_digest = first.setdefault(baseline_key(pt), (out / point_tag(pt), digest))
        if src != out / point_tag(pt):
            with out_lock(out / point_tag(pt)):
                shared = share_baseline(src, out / point_tag(pt), seeds, src_digest, digest)
            if progress and shared:
                print(f"{point_tag(pt)}: {shared} {BASELINE} runs shared from {src.name} (the same plant for the "
                      "fixed rate)", flush=True)
        r = compare([BASELINE, controller], seeds, out / point_tag(pt), T=T, dt=dt, workers=workers,
                    calibration=str(cal) if cal else calibration, progress=progress, scheduler=scheduler,
                    plant=plant, scenario=scenario,
                    on_start=None if on_start is None else (lambda reused, start=on_start: start()))
        on_start = None
        paired = r["paired"].get(controller, {})
        rows.append({"point": pt, "T_s": r["T_s"], "dt_s": dt, "paired_seeds": r["paired_seeds"],
                     "errors": r["errors"], "paired": {k: paired[k] for k in FRONTIER_METRICS if k in paired},
                     "design_calibration": str(cal) if cal else None,
                     "means": loop_means(out / point_tag(pt), [BASELINE, controller], r["paired_seeds"])})
        if r["interrupted"]:
            rep["interrupted"] = True
            break
    write_json(out / "frontier.json", rep, indent=1)
    (out / "frontier.md").write_text(format_frontier(rep) + "\n")
    return rep


def format_frontier(rep: dict) -> str:
    knobs = list(rep["grid"])
    head = (f"Scenario {rep.get('scenario', '?')}. Paired differences of {rep['controller']} against the fixed-rate "
            f"meter ({rep['baseline']}) at each "
            f"grid point, % of the fixed-rate value, mean over the common seeds (seed set "
            f"{rep.get('seed_set', 'custom')}) with the 95 % t interval (n.s.: the interval holds 0); below each "
            "row with a tail, the seeds made worse and the worst seed.")
    cols = knobs + ["T (s)", "seeds"] + [PAIRED_METRICS[k] for k in FRONTIER_METRICS]
    lines = [head, "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in rep["points"]:
        cells = [f"{r['point'][k]:g}" for k in knobs] + [f"{r['T_s']:g}", str(len(r["paired_seeds"]))]
        cells += [fmt_cell(r["paired"][k]) if k in r["paired"] else "-" for k in FRONTIER_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
        if any("tail" in r["paired"].get(k, {}) for k in FRONTIER_METRICS):
            tails = [fmt_tail(r["paired"][k]) if "tail" in r["paired"].get(k, {}) else "" for k in FRONTIER_METRICS]
            lines.append("| " + " | ".join([""] * (len(knobs) + 2) + tails) + " |")
    if any(r.get("means") for r in rep["points"]):
        cols = knobs + ["controller"] + [lab for _, lab, _ in LOOP_MEANS]
        lines += ["", "What the loop did, means over the paired seeds:", "",
                  "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for r in rep["points"]:
            for n, m in r.get("means", {}).items():
                cells = [f"{r['point'][k]:g}" for k in knobs] + [n] + [f"{m[k]:.3g}" for k, _, _ in LOOP_MEANS]
                lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
