"""Helpers shared by every runner of many independent runs (studies, the SUMO comparison): Dask
clients with a short connection timeout, local workers that leave Ctrl-C to the client, atomic
artifact files. dask is imported only when a cluster is used (an optional heavy dependency)."""

from __future__ import annotations

import contextlib
import os
import re
import signal
from pathlib import Path

import numpy as np


def save_artifact(d: str, rid: str, **arrays) -> None:
    """Arrays of one run as ``<d>/<rid>.npz``, written atomically (a temporary file, then renamed)."""
    p = Path(d)
    p.mkdir(parents=True, exist_ok=True)
    tmp = p / f".{rid}.tmp.npz"
    np.savez_compressed(tmp, **arrays)
    os.replace(tmp, p / f"{rid}.npz")


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def ignore_ctrl_c_in_workers(client) -> None:
    """Make the processes of a local cluster ignore Ctrl-C: the terminal sends SIGINT to the whole
    process group, and the client (this process) alone handles it (keeps what finished, closes the
    cluster); otherwise every worker prints its own traceback."""
    with contextlib.suppress(Exception):
        client.run(_ignore_sigint)
        client.run(_ignore_sigint, nanny=True)


SCHEDULER_TIMEOUT_S = 5.0


def connect_scheduler(address: str, timeout: float = SCHEDULER_TIMEOUT_S):
    """A dask.distributed Client of the scheduler at `address` (tcp://host:port), or a ValueError
    naming --scheduler within `timeout` seconds when none answers."""
    from dask.distributed import Client  # lazy: dask.distributed (0.5 s import) only with --scheduler  # noqa: PLC0415

    if not re.fullmatch(r"(tcp|tls|inproc|ucx|ws|wss)://[^\s:/]+(:\d+)?/?|[^\s:/]+:\d+", address or ""):
        raise ValueError(f"--scheduler {address!r}: not a scheduler address (e.g. tcp://127.0.0.1:8786)")
    try:
        return Client(address, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as e:
        raise ValueError(f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s "
                         f"({type(e).__name__}); start one (dask scheduler) or leave --scheduler out "
                         "for a local cluster") from None
