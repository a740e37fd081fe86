"""Induction loops (SUMO e1 detectors) at the ends of the controlled segment, and their output.

``write_loops`` writes an additional file with one ``<inductionLoop>`` per mainline lane of the
segment edge ``seg`` at x = 0 (ids ``in_<lane>``) and at x = L (ids ``out_<lane>``), and one per lane of
the lane-drop edge ``down`` at the bottleneck count point (``bottleneck_position``; ids ``bn_<lane>``), aggregated by
SUMO every ``period`` seconds into one output file. ``read_loops`` parses SUMO's output
(``<interval begin end id nVehContrib ...>``) into arrays. These are SUMO's own counts, independent
of the plant's sensing (which samples vehicle positions through libsumo): the integration tests
compare the two.

SUMO counts a vehicle at an e1 loop when its front passes the loop's position during a step
(``nVehContrib``); a loop at the very end of the lane (pos = L) still counts the vehicles that leave
the lane in that step.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .network import EDGE_DOWN, EDGE_SEG, NetworkParams

LOOP_IN = "in"
LOOP_OUT = "out"
LOOP_BN = "bn"


def bottleneck_position(params: NetworkParams) -> float:
    """Lane position (m) on the lane-drop edge where the bottleneck discharge is counted: 100 m into
    the edge, or its middle if it is shorter."""
    return min(100.0, 0.5 * params.downstream_length)


def _check_time(what: str, value, allow_zero: bool = False) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and (value > 0 or (allow_zero and value == 0))):
        raise ValueError(f"{what} must be {'>= 0' if allow_zero else 'positive'} (s), got {value!r}")


def _write_additional(path: Path | str, tag: str, rows: list[dict]) -> Path:
    """An additional file holding one <tag .../> element per attribute dict."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"    <{tag} " + " ".join(f"{k}={quoteattr(v)}" for k, v in r.items()) + "/>" for r in rows]
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<additional>\n' + "\n".join(lines) + "\n</additional>\n")
    return path


def _parse_output(path: Path, what: str):
    """The root element of a SUMO output file, or None for a missing or empty file."""
    if not (path.is_file() and path.stat().st_size > 0):
        return None
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as e:  # a run killed before SUMO closed the file
        raise ValueError(f"{path}: unreadable SUMO {what} output ({e})") from None


def loop_ids(lanes: int) -> dict[str, list[str]]:
    """{"in": ["in_0", ...], "out": ["out_0", ...]}: one loop per lane (0 = rightmost)."""
    return {end: [f"{end}_{i}" for i in range(lanes)] for end in (LOOP_IN, LOOP_OUT)}


def write_loops(path: Path | str, params: NetworkParams, period: float, output_file: Path | str) -> Path:
    """Write e1 loops on every lane of the segment at x = 0 and x = L (the end of its last edge), and on every lane of ``down`` at
    ``bottleneck_position``, into the additional file ``path``.

    period: aggregation interval (s) of SUMO's detector output; output_file: where SUMO writes it.
    """
    _check_time("loop period", period)
    out = str(Path(output_file).resolve())
    last, a, b = params.segment_pieces()[-1]  # x = L: the end of the segment's last edge (seg without gantries)
    rows = [dict(id=f"{end}_{i}", lane=f"{edge}_{i}", pos=f"{pos:.3f}", period=f"{period:g}", file=out,
                 friendlyPos="true")
            for end, edge, pos in ((LOOP_IN, EDGE_SEG, 0.0), (LOOP_OUT, last, b - a)) for i in range(params.lanes)]
    rows += [dict(id=f"{LOOP_BN}_{i}", lane=f"{EDGE_DOWN}_{i}", pos=f"{bottleneck_position(params):.3f}",
                  period=f"{period:g}", file=out, friendlyPos="true") for i in range(params.bottleneck_lanes)]
    return _write_additional(path, "inductionLoop", rows)


@dataclass(frozen=True)
class LoopData:
    """Parsed e1 output: per detector id, interval begin/end (s, SUMO time) and vehicle counts."""

    begin: dict[str, np.ndarray]
    end: dict[str, np.ndarray]
    count: dict[str, np.ndarray]

    def ids(self) -> list[str]:
        return sorted(self.count)

    def total(self, prefix: str, t0: float = -math.inf, t1: float = math.inf) -> int:
        """Vehicles counted by all loops whose id starts with ``prefix + '_'`` (e.g. "out": every lane
        at x = L) over the intervals lying inside [t0, t1] (SUMO time, s)."""
        n = 0
        for k, c in self.count.items():
            if k.startswith(prefix + "_"):
                m = (self.begin[k] >= t0 - 1e-6) & (self.end[k] <= t1 + 1e-6)
                n += int(c[m].sum())
        return n

    def per_period(self, prefix: str, t0: float, dt: float, n: int) -> np.ndarray:
        """Vehicles per period [t0 + k dt, t0 + (k + 1) dt), k < n, summed over the lanes; an interval
        counts in the period holding its begin (exact when the loop period divides dt and t0)."""
        out = np.zeros(n)
        for k, c in self.count.items():
            if not k.startswith(prefix + "_"):
                continue
            idx = np.floor((self.begin[k] - t0) / dt + 1e-9).astype(int)
            inside = (idx >= 0) & (idx < n) & (self.end[k] <= t0 + n * dt + 1e-6)
            np.add.at(out, idx[inside], c[inside])
        return out


def read_loops(path: Path | str) -> LoopData:
    """Parse SUMO's e1 detector output file (an empty or missing file gives no intervals)."""
    begin: dict[str, list] = {}
    end: dict[str, list] = {}
    count: dict[str, list] = {}
    root = _parse_output(Path(path), "detector")
    if root is not None:
        for iv in root.iter("interval"):
            k = iv.get("id")
            begin.setdefault(k, []).append(float(iv.get("begin")))
            end.setdefault(k, []).append(float(iv.get("end")))
            count.setdefault(k, []).append(int(float(iv.get("nVehContrib"))))
    return LoopData({k: np.asarray(v) for k, v in begin.items()}, {k: np.asarray(v) for k, v in end.items()},
                    {k: np.asarray(v, dtype=np.int64) for k, v in count.items()})


# ---------------------------------------------------------------------------------------- emissions
EMISSIONS_ID = "emissions"


def write_emissions(path: Path | str, period: float, output_file: Path | str, begin: float = 0.0) -> Path:
    """Write SUMO's emission edge data (``<edgeData type="emissions">``, internal edges included) into
    the additional file ``path``: per edge and interval of ``period`` seconds, the fuel and CO2 (mg) of
    every vehicle on it by the vehicle's emission class (SUMO's HBEFA4 model), one evaluation per
    vehicle and step inside SUMO (no emissions device and no per-vehicle query is needed). Nothing is
    computed before ``begin`` (s, SUMO time; the plant's control start)."""
    _check_time("emission period", period)
    _check_time("emission begin", begin, allow_zero=True)
    attrs = dict(id=EMISSIONS_ID, type="emissions", file=str(Path(output_file).resolve()), period=f"{period:g}",
                 begin=f"{begin:g}", withInternal="true", excludeEmpty="true")
    return _write_additional(path, "edgeData", [attrs])


@dataclass(frozen=True)
class EmissionData:
    """Parsed emission edge data: one row per (interval, edge): begin, end (s, SUMO time), edge id,
    fuel and CO2 (mg)."""

    begin: np.ndarray
    end: np.ndarray
    edge: np.ndarray
    fuel: np.ndarray
    co2: np.ndarray

    def total(self, t0: float = -math.inf, t1: float = math.inf, edges=None) -> tuple[float, float]:
        """(fuel, CO2) in mg over the intervals lying inside [t0, t1] (SUMO time), on the edges whose id
        is in ``edges`` or starts with one of its entries followed by "_" (internal lanes such as
        ":n_seg_0"), or on every edge (edges=None)."""
        m = (self.begin >= t0 - 1e-6) & (self.end <= t1 + 1e-6)
        if edges is not None:
            edges = tuple(edges)
            m &= np.array([e in edges or e.startswith(tuple(x + "_" for x in edges)) for e in self.edge], bool)
        return float(self.fuel[m].sum()), float(self.co2[m].sum())


def read_emissions(path: Path | str) -> EmissionData:
    """Parse SUMO's emission edge data output (an empty or missing file gives no rows)."""
    rows = []
    root = _parse_output(Path(path), "emission")
    if root is not None:
        for iv in root.iter("interval"):
            b, e = float(iv.get("begin")), float(iv.get("end"))
            for ed in iv.iter("edge"):
                rows.append((b, e, ed.get("id"), float(ed.get("fuel_abs", 0.0)), float(ed.get("CO2_abs", 0.0))))
    cols = list(zip(*rows)) if rows else [(), (), (), (), ()]
    return EmissionData(np.asarray(cols[0], float), np.asarray(cols[1], float), np.asarray(cols[2], dtype=object),
                        np.asarray(cols[3], float), np.asarray(cols[4], float))


@dataclass(frozen=True)
class SummaryData:
    """SUMO's summary output (``sumo_net.config.write_sumocfg`` writes summary.xml): per step its time
    (s, SUMO time, the step's begin), the vehicles running in the network and their mean speed (m/s;
    SUMO writes -1 when none runs)."""

    time: np.ndarray
    running: np.ndarray
    mean_speed: np.ndarray

    def distance(self, step: float, t0: float = -math.inf, t1: float = math.inf) -> float:
        """Vehicle distance travelled in the whole network (veh m) over the steps of length ``step``
        (s) that begin in [t0, t1): sum of running x mean speed x step (SUMO's Euler update advances
        a vehicle by its new speed x step)."""
        m = (self.time >= t0 - 1e-6) & (self.time < t1 - 1e-6) & (self.running > 0)
        return float(np.sum(self.running[m] * np.maximum(self.mean_speed[m], 0.0)) * step)


def read_summary(path: Path | str) -> SummaryData:
    """Parse SUMO's summary output (an empty or missing file gives no rows)."""
    rows = []
    root = _parse_output(Path(path), "summary")
    if root is not None:
        rows = [(float(e.get("time")), float(e.get("running", 0)), float(e.get("meanSpeed", -1)))
                for e in root.iter("step")]
    cols = list(zip(*rows)) if rows else [(), (), ()]
    return SummaryData(*(np.asarray(c, float) for c in cols))


# ---------------------------------------------------------------------------------------- cell detectors
CELL_PREFIX = "cell"
FRONT_PREFIX = "front"


def cell_detector_id(group: str, lane: int, cell: int) -> str:
    """Id of the lane-area detector of a vType group (``length_groups``) on a lane of ``seg`` and a cell."""
    return f"{CELL_PREFIX}_{group}_{lane}_{cell}"


def length_groups(vtypes) -> list[tuple[str, float, str]]:
    """The vTypes of one length share their detectors (a detector's extent depends only on the length):
    (group id, length in m, the space-separated vType ids of SUMO's ``vTypes`` attribute) per distinct
    length, in order of first appearance; the group id is the first vType's id."""
    groups: dict[float, list[str]] = {}
    for vtype, length in vtypes:
        groups.setdefault(round(float(length), 6), []).append(vtype)
    return [(ids[0], length, " ".join(ids)) for length, ids in groups.items()]


def write_cells(path: Path | str, params: NetworkParams, x_edges, vtypes, period: float,
                output_file: Path | str, front: tuple[str, float] | None = None) -> Path:
    """Lane-area (e2) detectors whose totals are the front-point Edie totals of the sensing cells.

    A SUMO lane-area detector on [s, e] holds a vehicle of length l while any part of it is on
    [s, e], i.e. while its front is in (s, e + l); SUMO credits the fraction of each step the vehicle
    spends there (``sampledSeconds``, entry and exit times interpolated linearly for the Euler update)
    and its speed weighted by that time (``meanSpeed``). One detector per vType length (``vTypes``:
    only the types of that length count, ``length_groups``), per lane of ``seg`` and per cell
    [x_j, x_{j+1}) on [x_j, x_{j+1} - l] therefore holds a vehicle exactly while its front is in the
    cell: sampledSeconds is the cell's time spent and meanSpeed x sampledSeconds the distance travelled
    in it, Edie's totals by the front position, summed over the lanes and groups. vtypes: (id, length
    in m) pairs; every length must be shorter than the smallest cell. period: aggregation interval (s); output_file: SUMO's e2 output.
    front: (edge before ``seg``, its length in m): also the front-crossing loops of
    ``front_loop_rows`` at x = 0 and x = L, into the same output (written before the flush detectors).
    """
    _check_time("cell detector period", period)
    xe = np.asarray(x_edges, dtype=float)
    if xe.ndim != 1 or xe.size < 2 or np.any(np.diff(xe) <= 0) or xe[0] < 0 or xe[-1] > params.segment_length + 1e-9:
        raise ValueError(f"cell edges must increase within [0, {params.segment_length:g}] m")
    out = str(Path(output_file).resolve())
    rows = []
    for vtype, length in vtypes:
        if not (math.isfinite(length) and 0 < length < float(np.diff(xe).min()) - 0.1):
            raise ValueError(f"vType {vtype}: length {length!r} m must be positive and shorter than the "
                             f"cells ({float(np.diff(xe).min()):g} m) by at least 0.1 m")
    for group, length, members in length_groups(vtypes):
        for i in range(params.lanes):
            for j in range(xe.size - 1):
                rows.append(dict(id=cell_detector_id(group, i, j), lane=f"{EDGE_SEG}_{i}", pos=f"{xe[j]:.6f}",
                                 endPos=f"{xe[j + 1] - length:.6f}", period=f"{period:g}", file=out,
                                 vTypes=members))
    loops = front_loop_rows(params, vtypes, period, out, *front) if front is not None else []
    # SUMO's file output is buffered (not flushed at an interval's end): lane-area detectors of the
    # same period written after the cells, off the segment, push the cells' lines of each interval out of
    # the buffer before the next step (the plant checks that every interval it reads is complete)
    for k in range(FLUSH_DETECTORS):
        rows.append(dict(id=f"{FLUSH_PREFIX}_{k}", lane=f"{EDGE_DOWN}_0", pos="0", endPos="1",
                         period=f"{period:g}", file=out))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def line(tag, r):
        return f"    <{tag} " + " ".join(f"{k}={quoteattr(v)}" for k, v in r.items()) + "/>"

    body = [line("laneAreaDetector", r) for r in rows[: len(rows) - FLUSH_DETECTORS]]
    body += [line("inductionLoop", r) for r in loops]
    body += [line("laneAreaDetector", r) for r in rows[len(rows) - FLUSH_DETECTORS:]]
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<additional>\n' + "\n".join(body) + "\n</additional>\n")
    return path


FLUSH_PREFIX = "flush"
FLUSH_DETECTORS = 24  # x about 640 bytes per line at --precision 6: more than a 8 KiB stream buffer


def front_loop_rows(params: NetworkParams, vtypes, period: float, output_file: str, upstream_edge: str,
                    upstream_length: float) -> list[dict]:
    """e1 loops that count a vehicle when its FRONT crosses x = 0 and x = L (ids
    ``front_in_<group>_<lane>``, ``front_out_<group>_<lane>``, one per vType length as
    ``length_groups``; attribute dicts).

    SUMO's e1 loop counts a vehicle in ``nVehContrib`` when it has passed the loop completely, i.e.
    when its back passes; a loop of one vType placed l metres before a point (l its length) counts it
    when its front passes the point. For x = 0 the loops lie on the last l metres of the edge before
    ``seg`` (``upstream_edge`` of length ``upstream_length``), for x = L on ``seg``."""
    rows = []
    for vtype, length in vtypes:
        if not (math.isfinite(length) and 0 < length < min(upstream_length, params.segment_length)):
            raise ValueError(f"vType {vtype}: length {length!r} m does not fit before x = 0 or x = L")
    for group, length, members in length_groups(vtypes):
        for i in range(params.lanes):
            rows.append(dict(id=f"{FRONT_PREFIX}_{LOOP_IN}_{group}_{i}", lane=f"{upstream_edge}_{i}",
                             pos=f"{upstream_length - length:.6f}", period=f"{period:g}", file=output_file,
                             vTypes=members))
            rows.append(dict(id=f"{FRONT_PREFIX}_{LOOP_OUT}_{group}_{i}", lane=f"{EDGE_SEG}_{i}",
                             pos=f"{params.segment_length - length:.6f}", period=f"{period:g}", file=output_file,
                             vTypes=members))
    return rows
