"""Measured run costs on this machine: what a plan's time estimate is made from.

Every SUMO closed loop and every PDE run of a study appends its wall time to a small JSON file (the
last ``KEEP`` runs of each kind); ``estimate`` turns the median of those into the expected wall time
of a new run, and says so. Until a kind has ``MIN_SAMPLES`` runs on this machine, the estimate is a
stated default (measured on the 2-core reference machine).

The file is ``$COSIM_COSTS`` if set, else ``$XDG_CACHE_HOME/cosim/run-costs.json`` (``~/.cache`` by
default). It is a cache: when it cannot be read or written (a read-only home), the defaults are used
and the plans say "default"; no run ever fails because of it.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import tempfile
from pathlib import Path

KEEP = 50  # the most recent runs of each kind that the estimate is made from
MIN_SAMPLES = 3  # fewer measured runs than this: the default is used
MIN_SUMO_SIM_S = 300.0  # shorter SUMO runs (tests, probes) are dominated by the start: not recorded

# Defaults (the 2-core reference machine, docs/sumo.md): a SUMO run costs about 1/200 wall s per
# simulated s plus 5 s to build and start, a PDE study run about 2 s.
DEFAULT_SUMO_S_PER_SIM_S = 1.0 / 200.0
DEFAULT_SUMO_START_S = 5.0
DEFAULT_PDE_RUN_S = 2.0


def cost_file() -> Path:
    env = os.environ.get("COSIM_COSTS")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cosim" / "run-costs.json"


def _load(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _samples(data: dict, kind: str) -> list[float]:
    vals = data.get(kind, [])
    if not isinstance(vals, list):
        return []
    return [float(v) for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)
            and math.isfinite(v) and v > 0]


def record(kind: str, values: list[float]) -> None:
    """Append measured costs: kind "sumo" (wall s per simulated s, start included) or "pde" (wall s
    of one run). Several processes may record at once: the file is replaced atomically under an
    advisory lock, and a failure to write is ignored (it is a cache)."""
    new = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v) and v > 0]
    if not new:
        return
    path = cost_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path.with_suffix(".lock"), "a") as lock:
            _lock(lock)
            data = _load(path)
            data[kind] = (_samples(data, kind) + new)[-KEEP:]
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".run-costs.")
            with os.fdopen(fd, "w") as fh:
                json.dump(data, fh)
            os.replace(tmp, path)
    except OSError:
        return


def _lock(fh) -> None:
    try:
        import fcntl  # noqa: PLC0415  (POSIX only; elsewhere the atomic replace alone)

        fcntl.flock(fh, fcntl.LOCK_EX)
    except (ImportError, OSError):
        pass


def record_sumo(sim_s: float, wall_s: float) -> None:
    """One SUMO run of sim_s simulated s (warm-up included) that took wall_s."""
    if sim_s >= MIN_SUMO_SIM_S and wall_s > 0:
        record("sumo", [wall_s / sim_s])


def estimate_sumo(sim_s: float) -> tuple[float, str]:
    """(expected wall s of one SUMO run of sim_s simulated s, how that was estimated)."""
    got = _samples(_load(cost_file()), "sumo")
    if len(got) >= MIN_SAMPLES:
        rate = statistics.median(got)
        return sim_s * rate, (f"measured here: median of the last {len(got)} SUMO runs, "
                              f"{1000 * rate:.1f} s per 1000 simulated s")
    est = DEFAULT_SUMO_START_S + sim_s * DEFAULT_SUMO_S_PER_SIM_S
    return est, (f"default until {MIN_SAMPLES} SUMO runs are measured here: {DEFAULT_SUMO_START_S:g} s to "
                 f"start + {1000 * DEFAULT_SUMO_S_PER_SIM_S:g} s per 1000 simulated s")


def estimate_pde() -> tuple[float, str]:
    """(expected wall s of one PDE study run, how that was estimated)."""
    got = _samples(_load(cost_file()), "pde")
    if len(got) >= MIN_SAMPLES:
        return statistics.median(got), f"measured here: median of the last {len(got)} PDE runs"
    return DEFAULT_PDE_RUN_S, f"default until {MIN_SAMPLES} PDE runs are measured here"
