"""Sensing by SUMO's own detectors: the cells' Edie totals aggregated inside SUMO, read per interval.

``SensingParams.source = "detectors"`` (``cosim sumo --sensing detectors``): instead of reading the
position and speed of every vehicle near the segment every SUMO step and computing Edie's totals
in Python, the plant adds lane-area (e2) detectors per vType, lane and cell whose ``sampledSeconds``
and ``meanSpeed`` are the front-point Edie totals of the cell (``sumo_net.detectors.write_cells``),
and e1 loops placed one vehicle length before x = 0 and x = L that count the front crossings
(``front_loop_rows``), written into the same output. SUMO writes their intervals to its detector output file, flushed at every
interval end; ``CellOutput.poll`` reads the new complete lines. No vehicle is read per step for
sensing.

libsumo's lane-area getters give an interval's mean speed, occupancy and vehicle number but not its
time spent, so the output file is read (at ``--precision 6``, which the plant sets in this mode).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

_E2 = re.compile(r'<interval begin="([^"]+)" end="([^"]+)" id="([^"]+)" sampledSeconds="([^"]+)"'
                 r'[^>]*? meanSpeed="([^"]+)"')
_E1 = re.compile(r'<interval begin="([^"]+)" end="([^"]+)" id="([^"]+)" nVehContrib="([^"]+)"')


class CellOutput:
    """Incremental reader of SUMO's e2 output of the cell detectors.

    columns: detector id -> cell index; n_cells; period (s) of the intervals; h: SUMO step (s).
    After ``poll`` every complete interval is kept as (tts, ttd) per cell, all lanes and types summed
    (veh s, veh m), keyed by its first SUMO step."""

    def __init__(self, path: Path | str, columns: dict[str, int], n_cells: int, period: float, h: float):
        self.path = Path(path)
        self.columns = columns
        self.n_cells = n_cells
        self.period = period
        self.h = h
        self._offset = 0
        self._partial: dict[int, list] = {}  # interval -> [tts, ttd, detectors seen]
        self.intervals: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.crossings: dict[tuple[str, int], int] = {}  # ("in" | "out", first step) -> front crossings

    def crossed(self, side: str, t_lo: float, t_hi: float) -> int:
        """Front crossings at x = 0 ("in") or x = L ("out") over [t_lo, t_hi] (SUMO time, s; whole
        intervals, polled first)."""
        self.totals(t_lo, t_hi)  # polls, and checks that the cells' intervals are complete
        p = int(round(self.period / self.h))
        return sum(self.crossings.get((side, k), 0) for k in range(self._step(t_lo), self._step(t_hi), p))

    def _step(self, t: float | str) -> int:
        return int(round(float(t) / self.h))

    def poll(self) -> None:
        """Read the lines SUMO has written since the last poll (complete lines only)."""
        if not self.path.is_file():
            return
        with open(self.path, "rb") as f:
            f.seek(self._offset)
            data = f.read()
        end = data.rfind(b"\n")
        if end < 0:
            return
        self._offset += end + 1
        n_det = len(self.columns)
        text = data[: end + 1].decode("utf-8", "replace")
        for b, e, det, n in _E1.findall(text):  # the front-crossing loops (same file)
            if det.startswith("front_") and abs(float(e) - float(b) - self.period) <= 1e-6:
                side = "in" if det.startswith("front_in_") else "out"
                key = (side, self._step(b))
                self.crossings[key] = self.crossings.get(key, 0) + int(float(n))
        for b, e, det, ss, ms in _E2.findall(text):
            j = self.columns.get(det)
            if j is None:
                continue
            k = self._step(b)
            if abs(float(e) - float(b) - self.period) > 1e-6:  # the last, partial interval at close
                continue
            rec = self._partial.get(k)
            if rec is None:
                rec = self._partial[k] = [np.zeros(self.n_cells), np.zeros(self.n_cells), 0]
            tts = float(ss)
            rec[0][j] += tts
            if tts > 0:
                rec[1][j] += float(ms) * tts
            rec[2] += 1
            if rec[2] == n_det:
                self.intervals[k] = (rec[0], rec[1])
                del self._partial[k]

    def totals(self, t_lo: float, t_hi: float) -> tuple[np.ndarray, np.ndarray]:
        """(tts, ttd) per cell over [t_lo, t_hi] (SUMO time, s; whole intervals, polled first)."""
        k_lo, k_hi = self._step(t_lo), self._step(t_hi)
        p = int(round(self.period / self.h))
        if (k_hi - k_lo) % p or k_lo % p:
            raise ValueError(f"[{t_lo:g}, {t_hi:g}] s is not a whole number of detector intervals of {self.period:g} s")
        self.poll()
        tts, ttd = np.zeros(self.n_cells), np.zeros(self.n_cells)
        for k in range(k_lo, k_hi, p):
            iv = self.intervals.get(k)
            if iv is None:
                raise RuntimeError(f"SUMO's cell detectors have no complete interval at {k * self.h:g} s "
                                   f"({self.path})")
            tts += iv[0]
            ttd += iv[1]
        return tts, ttd

    def grid(self, t0: float, n_t: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(tts, ttd) of shape (n_t, n_cells) on the cells [t0 + i dt, t0 + (i + 1) dt)."""
        tts = np.zeros((n_t, self.n_cells))
        ttd = np.zeros((n_t, self.n_cells))
        for i in range(n_t):
            tts[i], ttd[i] = self.totals(t0 + i * dt, t0 + (i + 1) * dt)
        return tts, ttd


def interval(warmup: float, h: float, *periods: float | None) -> float:
    """The detectors' aggregation interval: the largest whole number of SUMO steps h dividing the
    warm-up and every given period (s; None entries are skipped)."""
    g = int(round(warmup / h))
    for p in periods:
        if p is not None:
            g = math.gcd(g, int(round(p / h)))
    if g <= 0:
        raise ValueError("the detector interval needs a positive warm-up or period")
    return g * h
