"""NGSIM-style export of the SUMO plant's trajectory samples (via calibration.readers.write_ngsim).

Lane numbering follows NGSIM: 1 = leftmost (median) mainline lane, ``lanes`` = rightmost, and
``lanes + 1`` = the acceleration lane (the plant logs 0 = rightmost mainline lane and -1 = the
acceleration lane). Times are the plant's time (s since control start, SUMO steps of 0.5 s by
default), positions x (m) along the mainline from the start of the controlled segment; the writer
converts to ft and ft/s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def ngsim_lanes(lane: np.ndarray, lanes: int) -> np.ndarray:
    """Plant lane labels (0 = rightmost, -1 = acceleration lane) -> NGSIM (1 = leftmost)."""
    return lanes - np.asarray(lane, dtype=np.int64)


def export_ngsim(trajectories: dict, path: str | Path, lanes: int = 3, vehicle_length: float = 5.0) -> dict:
    """Write the samples of ``SumoPlant.trajectories()`` (or ``run_sumo(..., keep_trajectories=True)
    .extras["trajectories"]``) as an NGSIM native table; returns the map SUMO id -> written Vehicle_ID."""
    from calibration.readers import write_ngsim  # lazy: pandas (0.5 s import) only for an export; `cosim --help` loads this module

    tr = trajectories
    return write_ngsim(path, tr["vehicle_id"], tr["t"], tr["x"], np.maximum(tr["v"], 0.0),
                       ngsim_lanes(tr["lane"], lanes), length=vehicle_length)
