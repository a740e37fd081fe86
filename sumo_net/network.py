"""Freeway on-ramp network for the SUMO co-simulation, generated from plain XML with netconvert.

Layout (mainline along y = 0, x in metres measured from the start of the controlled segment):

    up (buffer)      seg (controlled, x in [0, L])      acc (lanes + 1)     pre (lanes)   down (bottleneck)
    [-buffer, 0] --> [0, L] ------------------------> [L, L+acc] ------> [.., ..] -----> [.., ..]
                                                       ^ lane 0 = acceleration lane
                               ramp --> [meter TL] --> ramp_out

- ``up``: upstream buffer edge, so vehicles are inserted upstream of the controlled segment.
- ``vsl`` (only with ``vsl_length > 0``): the last ``vsl_length`` m of the buffer before x = 0 as an edge
  of its own, the variable-speed-limit zone of the inlet actuator (``up`` is shortened by as much; the
  default 0 writes the network files of a network without it).
- ``seg``: the controlled mainline segment (the PDE domain [0, L]). With speed-limit gantries inside the
  segment (``gantries``: positions x_1 < x_2 < ... in (0, L)) it is cut into pieces ``seg``, ``seg1``,
  ``seg2``, ... (``segment_pieces``): the ``vsl_length`` m upstream of each gantry is a piece of its own, the
  gantry's speed-limit zone (``gantry_edges``), so that its limit sets the flow across the gantry; the
  pieces cover [0, L] without a gap (same lanes and limit). Without gantries the files are those of before
  the option.
- ``ramp`` -> ``meter`` (traffic light, the ramp meter) -> ``ramp_out``: the on-ramp; its queue is
  stored on ``ramp``. ``ramp_out`` joins the mainline at x = L as lane 0 of ``acc``.
- ``acc``: ``lanes + 1`` lanes, lane 0 is the acceleration lane; it ends at x = L + acc, ramp vehicles
  must have merged by then.
- ``pre``: ``lanes`` lanes between the end of the acceleration lane and the lane drop.
- ``down``: ``bottleneck_lanes`` lanes (fewer than ``lanes``): the lane drop (a zipper node) makes the
  merge capacity-limited, so the mainline discharge at x = L is the bottleneck capacity minus the
  metered ramp flow.

All lengths in m, speeds in m/s. Edge lengths are written explicitly so that lane positions on
``seg`` are exactly x in [0, L]. Nothing here imports SUMO's Python packages; only the ``netconvert``
binary is called.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
import subprocess
from dataclasses import asdict, dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

# Edge and node ids used by the plant (cosim/sumo) and the tests.
EDGE_UP = "up"
EDGE_VSL = "vsl"  # the variable-speed-limit zone before x = 0 (only when NetworkParams.vsl_length > 0)
EDGE_SEG = "seg"
EDGE_ACC = "acc"
EDGE_PRE = "pre"
EDGE_DOWN = "down"
EDGE_RAMP = "ramp"
EDGE_RAMP_OUT = "ramp_out"
METER_TLS = "meter"
MAINLINE_ROUTE = (EDGE_UP, EDGE_SEG, EDGE_ACC, EDGE_PRE, EDGE_DOWN)  # without a VSL zone
RAMP_ROUTE = (EDGE_RAMP, EDGE_RAMP_OUT, EDGE_ACC, EDGE_PRE, EDGE_DOWN)


MIN_INSERTION = 50.0  # m of the buffer edge ``up`` left before a VSL zone, where vehicles are inserted


def _check_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


@dataclass(frozen=True)
class NetworkParams:
    """Geometry and speeds of the on-ramp network (lengths in m, speeds in m/s).

    segment_length: controlled mainline segment L (the PDE domain).
    lanes: mainline lanes on the segment.
    buffer_length: upstream buffer edge where vehicles are inserted.
    ramp_length: on-ramp approach up to the meter's stop line (queue storage, about 7.5 m per car).
    meter_to_merge: ramp edge from the stop line to the merge (acceleration from standstill).
    accel_length: acceleration lane alongside the mainline after the merge. Design guides
        (e.g. AASHTO for 100 km/h mainline from a 50-60 km/h ramp) ask for roughly 200-300 m.
    pre_drop_length: mainline stretch between the end of the acceleration lane and the lane drop.
    bottleneck_lanes: lanes after the lane drop (< lanes): the capacity-limiting bottleneck.
    downstream_length: bottleneck edge length (long enough for the queue to discharge freely).
    speed_mainline, speed_ramp: speed limits.
    lane_width: lane width (geometry only).
    ramp_lanes: lanes of the ramp approach at the meter (1 or 2). With 2, each lane has its own
        signal head (traffic-light link 0: ramp lane 0, the right one; link 1: ramp lane 1); both feed
        the single lane of ``ramp_out``. The default 1 writes the network files of a network without it.
    vsl_length: length (m) of the variable-speed-limit zone, the last stretch of the buffer before
        x = 0 as its own edge ``vsl`` (0, the default: no zone, the network files of a network without it);
        it must leave at least MIN_INSERTION m of ``up`` for the insertion of vehicles.
    speed_bottleneck: speed limit (m/s) of ``down``, after the lane drop (0, the default: speed_mainline,
        the network files of a network without it); a lower limit there is a second bottleneck (capacity
        about lanes / (headway + jam spacing / limit)) that does not depend on the lane drop's merge.
    gantries: positions (m, increasing, inside (0, L)) of speed-limit gantries along the segment; each
        one's zone is the ``vsl_length`` m upstream of it, an edge of its own (needs vsl_length > 0; zones
        may touch but not overlap: x_1 >= vsl_length, x_k - x_(k-1) >= vsl_length). () (the default): no
        gantry, the network files of a network without it.
    hov_lanes: the leftmost lanes of the mainline reserved for high-occupancy vehicles (SUMO vClass
        ``hov``, the mix's ``hov_share``) from the buffer to the network's end, as the I-80 site's lane 1;
        they keep the mainline speed past the bottleneck (``speed_bottleneck`` slows the others) and are
        not dropped (the drop takes the rightmost lanes). 0 (the default): none, the network files of a
        network without it.
    """

    segment_length: float = 1000.0
    lanes: int = 3
    buffer_length: float = 500.0
    ramp_length: float = 400.0
    meter_to_merge: float = 80.0
    accel_length: float = 250.0
    pre_drop_length: float = 150.0
    bottleneck_lanes: int = 2
    downstream_length: float = 500.0
    speed_mainline: float = 27.78  # 100 km/h
    speed_ramp: float = 16.67  # 60 km/h
    lane_width: float = 3.2
    ramp_lanes: int = 1
    vsl_length: float = 0.0
    speed_bottleneck: float = 0.0
    gantries: tuple[float, ...] = ()
    hov_lanes: int = 0

    def __post_init__(self) -> None:
        self._check_gantries()
        for name in (
            "segment_length",
            "buffer_length",
            "ramp_length",
            "meter_to_merge",
            "accel_length",
            "pre_drop_length",
            "downstream_length",
            "speed_mainline",
            "speed_ramp",
            "lane_width",
        ):
            _check_positive(name, getattr(self, name))
        if not isinstance(self.lanes, int) or self.lanes < 2:
            raise ValueError(f"lanes must be an integer >= 2, got {self.lanes!r}")
        if not isinstance(self.bottleneck_lanes, int) or not 1 <= self.bottleneck_lanes <= self.lanes:
            raise ValueError(
                f"bottleneck_lanes must be an integer in [1, lanes] = [1, {self.lanes}], "
                f"got {self.bottleneck_lanes!r}"
            )
        if (isinstance(self.hov_lanes, bool) or not isinstance(self.hov_lanes, int)
                or not 0 <= self.hov_lanes < self.bottleneck_lanes):
            raise ValueError(f"hov_lanes must be an integer in [0, bottleneck_lanes - 1] = [0, {self.bottleneck_lanes - 1}] "
                             f"(a general lane everywhere), got {self.hov_lanes!r}")
        if not (isinstance(self.vsl_length, (int, float)) and math.isfinite(self.vsl_length)
                and 0.0 <= self.vsl_length <= self.buffer_length - MIN_INSERTION):
            raise ValueError(f"vsl_length must be in [0, buffer_length - {MIN_INSERTION:g}] = "
                             f"[0, {self.buffer_length - MIN_INSERTION:g}] m (0: no VSL zone), got {self.vsl_length!r}")
        if not (isinstance(self.speed_bottleneck, (int, float)) and math.isfinite(self.speed_bottleneck)
                and 0.0 <= self.speed_bottleneck <= 70.0):
            raise ValueError(f"speed_bottleneck must be in [0, 70] m/s (0: the mainline speed), got {self.speed_bottleneck!r}")
        if not isinstance(self.ramp_lanes, int) or self.ramp_lanes not in (1, 2):
            raise ValueError(f"ramp_lanes must be 1 or 2 (lanes at the meter), got {self.ramp_lanes!r}")
        if self.accel_length < 100.0:
            raise ValueError(
                f"accel_length = {self.accel_length} m is too short for safe merging (need >= 100 m)"
            )
        if self.segment_length < 100.0:
            raise ValueError(f"segment_length must be >= 100 m, got {self.segment_length}")
        offset = self.ramp_offset()
        if self.meter_to_merge < offset + 1.0:
            raise ValueError(
                f"impossible geometry: meter_to_merge = {self.meter_to_merge} m is shorter than the ramp's "
                f"lateral offset from the mainline ((lanes + 3) x lane_width = {offset:.1f} m) plus 1 m; "
                "lengthen meter_to_merge or narrow the lanes"
            )

    def _check_gantries(self) -> None:
        g = self.gantries
        if isinstance(g, (str, bytes)) or not hasattr(g, "__iter__"):
            raise ValueError(f"gantries must be a list of positions (m), got {g!r}")
        g = tuple(g)
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in g):
            raise ValueError(f"gantries must be finite positions (m), got {g!r}")
        g = tuple(float(x) for x in g)
        object.__setattr__(self, "gantries", g)
        if not g:
            return
        L, z = self.segment_length, self.vsl_length
        if not z > 0:
            raise ValueError("gantries need a zone length: vsl_length > 0 (the zone upstream of every gantry)")
        prev = 0.0
        for x in g:
            if not (x - z >= prev - 1e-9 and x < L - 1e-9):
                raise ValueError(f"gantries {list(g)} m: each must lie in (0, {L:g}) m at least vsl_length = {z:g} m "
                                 "after the previous one (or after x = 0): the zones must not overlap")
            prev = x

    @property
    def has_gantries(self) -> bool:
        """Whether the segment has speed-limit gantries inside it."""
        return bool(self.gantries)

    def segment_pieces(self) -> tuple[tuple[str, float, float], ...]:
        """The edges of the segment [0, L] as (edge id, x start, x end), in order: ``seg`` alone without
        gantries; with them, cut at every gantry and at the start of its zone (``seg``, ``seg1``, ...)."""
        cuts = sorted({0.0, *(x - self.vsl_length for x in self.gantries), *self.gantries} - {self.segment_length})
        cuts = [c for i, c in enumerate(cuts) if i == 0 or c - cuts[i - 1] > 1e-9]
        ends = [*cuts[1:], self.segment_length]
        return tuple((EDGE_SEG if j == 0 else f"{EDGE_SEG}{j}", a, b) for j, (a, b) in enumerate(zip(cuts, ends)))

    def gantry_edges(self) -> tuple[str, ...]:
        """The zone edge of every gantry (the piece that ends at it), in the order of ``gantries``."""
        ends = {round(b, 6): e for e, _, b in self.segment_pieces()}
        return tuple(ends[round(x, 6)] for x in self.gantries)

    def ramp_offset(self) -> float:
        """Lateral distance (m) of the parallel ramp approach from the mainline axis."""
        return (self.lanes + 3) * self.lane_width

    def to_dict(self) -> dict:
        """The fields as a dict; vsl_length only when there is a zone (without one the dict, hence the
        plant digest of a finished case, is the one of a network without it)."""
        d = asdict(self)
        if not self.vsl_length:
            del d["vsl_length"]
        if not self.speed_bottleneck:
            del d["speed_bottleneck"]
        if self.gantries:
            d["gantries"] = list(self.gantries)
        else:
            del d["gantries"]
        if not self.hov_lanes:
            del d["hov_lanes"]
        return d

    def hov_lane_indices(self, edge: str) -> tuple[int, ...]:
        """SUMO lane indices of the HOV lanes on a mainline edge (the leftmost ``hov_lanes``; the
        acceleration edge has one lane more, the bottleneck edge ``bottleneck_lanes``)."""
        n = {EDGE_ACC: self.lanes + 1, EDGE_DOWN: self.bottleneck_lanes}.get(edge, self.lanes)
        return tuple(range(n - self.hov_lanes, n))

    @property
    def has_vsl(self) -> bool:
        """Whether the network has the variable-speed-limit zone (edge ``vsl``)."""
        return self.vsl_length > 0

    def mainline_route(self) -> tuple[str, ...]:
        """Edges of the mainline route, the VSL zone included when there is one."""
        seg = tuple(e for e, _, _ in self.segment_pieces())
        if not self.has_vsl:
            return (EDGE_UP, *seg, *MAINLINE_ROUTE[2:])
        return (EDGE_UP, EDGE_VSL, *seg, *MAINLINE_ROUTE[2:])

    def edge_offsets(self) -> dict[str, float]:
        """Mainline coordinate x (m) of the start of each mainline edge (x = 0 at the segment start)."""
        L = self.segment_length
        zone = {EDGE_VSL: -self.vsl_length} if self.has_vsl else {}
        return {
            EDGE_UP: -self.buffer_length,
            **zone,
            **{e: a for e, a, _ in self.segment_pieces()},
            EDGE_ACC: L,
            EDGE_PRE: L + self.accel_length,
            EDGE_DOWN: L + self.accel_length + self.pre_drop_length,
        }


@dataclass(frozen=True)
class NetworkFiles:
    """Paths of the generated plain-XML inputs and the netconvert output."""

    net: Path
    nodes: Path
    edges: Path
    connections: Path
    types: Path
    tllogic: Path


def find_binary(name: str) -> str:
    """Path of a SUMO binary (``netconvert``, ``sumo``): the eclipse-sumo wheel first, then PATH."""
    candidates = []
    try:
        import sumo  # lazy: the eclipse-sumo wheel, consulted only when a binary is looked up (optional: PATH otherwise)

        candidates.append(Path(sumo.SUMO_HOME) / "bin" / name)
    except ImportError:
        pass
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return str(c)
    found = shutil.which(name)
    if found:
        return found
    raise FileNotFoundError(
        f"SUMO binary {name!r} not found: install the 'eclipse-sumo' wheel (pip install eclipse-sumo) "
        f"or put SUMO's bin folder on PATH"
    )


def _xml_attrs(**kw) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kw.items())


def _f(v: float) -> str:
    return f"{v:.3f}"


def write_plain_xml(params: NetworkParams, folder: Path | str) -> NetworkFiles:
    """Write nodes, edges, connections, edge types and the meter's traffic-light program."""
    p = params
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files = NetworkFiles(
        net=folder / "onramp.net.xml",
        nodes=folder / "onramp.nod.xml",
        edges=folder / "onramp.edg.xml",
        connections=folder / "onramp.con.xml",
        types=folder / "onramp.typ.xml",
        tllogic=folder / "onramp.tll.xml",
    )
    _write_rows(files.nodes, "nodes", "node", _nodes(p))
    _write_rows(files.edges, "edges", "edge", _edges(p))
    _write_rows(files.connections, "connections", "connection", _connections(p))
    _write_rows(
        files.types,
        "types",
        "type",
        [
            dict(id="mainline", priority=3, numLanes=p.lanes, speed=_f(p.speed_mainline), width=_f(p.lane_width)),
            dict(id="ramp", priority=2, numLanes=1, speed=_f(p.speed_ramp), width=_f(p.lane_width)),
        ],
    )
    _write_meter_program(p, files.tllogic)
    return files


def _write_rows(path: Path, root: str, tag: str, rows: list[dict]) -> None:
    """A plain-XML file: one element ``tag`` per row inside ``root``; a row's ``lanes`` (a list of dicts)
    become ``lane`` children."""
    def element(r: dict) -> str:
        r = dict(r)
        lanes = r.pop("lanes", ())
        if not lanes:
            return f"    <{tag} {_xml_attrs(**r)}/>"
        inner = "".join(f"\n        <lane {_xml_attrs(**ln)}/>" for ln in lanes)
        return f"    <{tag} {_xml_attrs(**r)}>{inner}\n    </{tag}>"

    body = "\n".join(element(r) for r in rows)
    path.write_text(f'<?xml version="1.0" encoding="UTF-8"?>\n<{root}>\n{body}\n</{root}>\n')


def _nodes(p: NetworkParams) -> list[dict]:
    """The nodes: the mainline's from the buffer's start to the network's end, the ramp's start and the meter."""
    L = p.segment_length
    off = p.edge_offsets()
    x_end = off[EDGE_DOWN] + p.downstream_length
    y_ramp = -p.ramp_offset()  # ramp runs parallel to the mainline, offset to the right
    # Ramp geometry: a straight approach parallel to the mainline ending at the meter, then a
    # diagonal to the merge node at x = L (length set explicitly below).
    dx_out = math.sqrt(max(p.meter_to_merge**2 - y_ramp**2, 1.0))
    x_meter = L - dx_out
    x_ramp0 = x_meter - p.ramp_length
    pieces = p.segment_pieces()
    return [
        dict(id="n_up", x=_f(off[EDGE_UP]), y=_f(0.0), type="priority"),
        *([dict(id="n_vsl", x=_f(-p.vsl_length), y=_f(0.0), type="priority")] if p.has_vsl else []),
        dict(id="n_seg", x=_f(0.0), y=_f(0.0), type="priority"),
        *(dict(id=f"n_{e}", x=_f(a), y=_f(0.0), type="priority") for e, a, _ in pieces[1:]),
        dict(id="n_merge", x=_f(L), y=_f(0.0), type="priority"),
        dict(id="n_accend", x=_f(off[EDGE_PRE]), y=_f(0.0), type="priority"),
        dict(id="n_drop", x=_f(off[EDGE_DOWN]), y=_f(0.0), type="zipper"),
        dict(id="n_end", x=_f(x_end), y=_f(0.0), type="priority"),
        dict(id="n_ramp", x=_f(x_ramp0), y=_f(y_ramp), type="priority"),
        dict(id=METER_TLS, x=_f(x_meter), y=_f(y_ramp), type="traffic_light", tl=METER_TLS),
    ]


def _edges(p: NetworkParams) -> list[dict]:
    """The edges: the buffer (with the speed-limit zone), the segment's pieces, acceleration, pre-drop and
    downstream edges, the ramp before and after the meter; the HOV lanes (``hov_lanes``) on every mainline
    edge, at the mainline speed."""
    edges = _plain_edges(p)
    if p.hov_lanes:
        ramp = {EDGE_RAMP, EDGE_RAMP_OUT}
        for e in edges:
            if e["id"] not in ramp:
                e["lanes"] = [dict(index=i, allow="hov", speed=_f(p.speed_mainline)) for i in p.hov_lane_indices(e["id"])]
    return edges


def _plain_edges(p: NetworkParams) -> list[dict]:
    """The edges without lane attributes."""
    pieces = p.segment_pieces()
    main = dict(type="mainline", speed=_f(p.speed_mainline))
    if p.has_vsl:  # the buffer in two edges: insertion (up), then the speed-limit zone (vsl) up to x = 0
        buffer = [
            dict(id=EDGE_UP, **{"from": "n_up"}, to="n_vsl", numLanes=p.lanes,
                 length=_f(p.buffer_length - p.vsl_length), **main),
            dict(id=EDGE_VSL, **{"from": "n_vsl"}, to="n_seg", numLanes=p.lanes, length=_f(p.vsl_length), **main),
        ]
    else:
        buffer = [dict(id=EDGE_UP, **{"from": "n_up"}, to="n_seg", numLanes=p.lanes, length=_f(p.buffer_length),
                       **main)]
    return [
        *buffer,
        *(dict(id=e, **{"from": f"n_{e}"}, to=f"n_{pieces[j + 1][0]}" if j + 1 < len(pieces) else "n_merge",
               numLanes=p.lanes, length=_f(b - a), **main) for j, (e, a, b) in enumerate(pieces)),
        dict(id=EDGE_ACC, **{"from": "n_merge"}, to="n_accend", numLanes=p.lanes + 1,
             length=_f(p.accel_length), **main),
        dict(id=EDGE_PRE, **{"from": "n_accend"}, to="n_drop", numLanes=p.lanes,
             length=_f(p.pre_drop_length), **main),
        dict(id=EDGE_DOWN, **{"from": "n_drop"}, to="n_end", numLanes=p.bottleneck_lanes,
             length=_f(p.downstream_length),
             **({**main, "speed": _f(p.speed_bottleneck)} if p.speed_bottleneck else main)),
        dict(id=EDGE_RAMP, **{"from": "n_ramp"}, to=METER_TLS, type="ramp", numLanes=p.ramp_lanes,
             speed=_f(p.speed_ramp), length=_f(p.ramp_length)),
        dict(id=EDGE_RAMP_OUT, **{"from": METER_TLS}, to="n_merge", type="ramp", numLanes=1,
             speed=_f(p.speed_ramp), length=_f(p.meter_to_merge)),
    ]


def _connections(p: NetworkParams) -> list[dict]:
    """Lane-to-lane connections: along the mainline, the ramp into the acceleration lane (one link per
    signal head), the lane drop."""
    pieces = p.segment_pieces()
    cons: list[dict] = []
    for i in range(p.lanes):
        if p.has_vsl:
            cons.append(dict(**{"from": EDGE_UP}, to=EDGE_VSL, fromLane=i, toLane=i))
            cons.append(dict(**{"from": EDGE_VSL}, to=EDGE_SEG, fromLane=i, toLane=i))
        else:
            cons.append(dict(**{"from": EDGE_UP}, to=EDGE_SEG, fromLane=i, toLane=i))
        for (e, _, _), (f, _, _) in zip(pieces[:-1], pieces[1:]):  # along the segment's pieces (gantries)
            cons.append(dict(**{"from": e}, to=f, fromLane=i, toLane=i))
        cons.append(dict(**{"from": pieces[-1][0]}, to=EDGE_ACC, fromLane=i, toLane=i + 1))
        cons.append(dict(**{"from": EDGE_ACC}, to=EDGE_PRE, fromLane=i + 1, toLane=i))
    # the acceleration lane (acc lane 0) ends: no connection, ramp vehicles change left before its end
    cons.append(dict(**{"from": EDGE_RAMP_OUT}, to=EDGE_ACC, fromLane=0, toLane=0))
    for i in range(p.ramp_lanes):  # one signal head (link) per ramp lane, all into the one lane of ramp_out
        cons.append(dict(**{"from": EDGE_RAMP}, to=EDGE_RAMP_OUT, fromLane=i, toLane=0, linkIndex=i))
    # lane drop: the rightmost `drop` lanes of `pre` zip into lane 0 of `down`
    drop = p.lanes - p.bottleneck_lanes
    for i in range(p.lanes):
        cons.append(dict(**{"from": EDGE_PRE}, to=EDGE_DOWN, fromLane=i, toLane=max(0, i - drop)))
    return cons


def _write_meter_program(p: NetworkParams, path: Path) -> None:
    """The meter's default traffic-light program (the plant overrides it every step)."""
    # Default meter program (the plant overrides it every step): one car per green at about
    # 900 veh/h per head; the controlled links are ramp lane i -> ramp_out (linkIndex i). Two heads
    # alternate (never green together: they feed one lane).
    if p.ramp_lanes == 1:
        phases = (("2", "G"), ("2", "r"))
    else:
        phases = (("2", "Gr"), ("2", "rG"))
    body = "".join(f'        <phase duration="{d}" state="{st}"/>\n' for d, st in phases)
    path.write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<tlLogics>\n'
        f'    <tlLogic {_xml_attrs(id=METER_TLS, type="static", programID="meter", offset=0)}>\n'
        + body + "    </tlLogic>\n</tlLogics>\n"
    )


def build_network(params: NetworkParams, folder: Path | str, netconvert: str | None = None) -> NetworkFiles:
    """Write the plain XML into ``folder`` and run netconvert to produce ``onramp.net.xml``.

    netconvert: path of the binary (default: ``find_binary("netconvert")``). Raises FileNotFoundError
    if the binary is missing or cannot be executed, RuntimeError with netconvert's messages if it
    fails (exit status != 0 or no network written).
    """
    files = write_plain_xml(params, folder)
    exe = netconvert or find_binary("netconvert")
    key = _plain_digest(files, exe)
    done = _BUILT.get(key)
    if done is not None:  # the same plain XML converted before in this process: the same bytes, up to
        # the input and output paths that netconvert writes into the file's header comment
        before, data = done
        for f in (files.nodes, files.edges, files.connections, files.types, files.tllogic, files.net):
            data = data.replace(f'value="{before / f.name}"'.encode(), f'value="{f}"'.encode(), 1)
        files.net.write_bytes(data)
        return files
    cmd = [
        exe,
        "--node-files", str(files.nodes),
        "--edge-files", str(files.edges),
        "--connection-files", str(files.connections),
        "--type-files", str(files.types),
        "--tllogic-files", str(files.tllogic),
        "--output-file", str(files.net),
        "--no-turnarounds", "true",
        "--offset.disable-normalization", "true",
        "--no-warnings", "true",
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except OSError as e:  # missing or non-executable binary
        raise FileNotFoundError(f"netconvert could not be run ({exe!r}): {e}") from e
    except subprocess.TimeoutExpired as e:
        raise RuntimeError(f"netconvert did not finish within {e.timeout} s ({exe!r})") from e
    if proc.returncode != 0 or not files.net.is_file():
        msg = "\n".join(m for m in (proc.stdout.strip(), proc.stderr.strip()) if m) or "(no message)"
        raise RuntimeError(f"netconvert failed (exit {proc.returncode}) building {files.net}:\n{msg}")
    if len(_BUILT) >= 16:
        _BUILT.pop(next(iter(_BUILT)))
    _BUILT[key] = (files.net.parent, files.net.read_bytes())
    return files


# netconvert's output per digest of its input files and binary, for this process (the 16 latest): a
# study runs many cases on one network, and netconvert (0.1-0.2 s a call) writes the same bytes for
# the same input
_BUILT: dict[str, tuple[Path, bytes]] = {}  # digest -> (folder, net.xml)


def _plain_digest(files: "NetworkFiles", exe: str) -> str:
    h = hashlib.sha256(str(exe).encode())
    for f in (files.nodes, files.edges, files.connections, files.types, files.tllogic):
        h.update(b"\0" + Path(f).read_bytes())
    return h.hexdigest()
