"""What `cosim` does around every command so that a failure ends in one line (a leaf: it imports no
other cli module): SIGTERM handled as Ctrl-C, library warnings held back and reported in the
project's words, the files a command wrote under --out listed (removed after a refusal, named after
an interruption or a machine failure), SUMO's refusals reduced to one line."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import warnings
from pathlib import Path

from cosim import costs

# How to continue an interrupted command (the commands that keep finished work say what they kept).
RESUME = {
    "study": "rerun it with --resume",
    "sumo-compare": "rerun the same command: finished runs in --out are reused",
    "sumo-frontier": "rerun the same command: finished runs in --out are reused",
    "sumo-realism": "rerun the same command with the same --out: finished seeds are reused",
    "sumo-drivers": "rerun the same command with the same --out",
    "main": "rerun it: finished SUMO runs in --out are reused",
}
MAX_NAMED = 3  # files named in one line; the rest are counted


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C (the same cleanup and the same message)."""


@contextlib.contextmanager
def sigterm_as_ctrl_c():
    """While the block runs, SIGTERM raises ``Terminated`` (a KeyboardInterrupt) in the main thread."""
    def handler(signum, frame):
        raise Terminated()

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (an embedding): leave SIGTERM as it is
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def held_warnings():
    """Hold the warnings raised while the block runs (the yielded list), instead of printing them
    with a source line beside the command's own output."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("ignore", DeprecationWarning)
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        yield caught


def warning_lines(caught, command: str) -> list[str]:
    """One line per distinct held warning: ``cosim CMD: warning: MESSAGE (CATEGORY from MODULE)``."""
    out, seen = [], set()
    for w in caught:
        msg = " ".join(str(w.message).split())
        if msg in seen:
            continue
        seen.add(msg)
        where = Path(w.filename).stem if w.filename else "?"
        out.append(f"cosim {command}: warning: {msg} ({w.category.__name__} in {where})")
    return out


class OutFiles:
    """The files under an output folder before a command, to tell afterwards which ones it wrote."""

    def __init__(self, out: str | None):
        self.out = Path(out) if out else None
        self.existed = self.out is not None and self.out.exists()
        self.before = self._files()

    def _files(self) -> dict[Path, int]:
        if self.out is None or not self.out.is_dir():
            return {}
        found = {}
        for p in self.out.rglob("*"):
            with contextlib.suppress(OSError):
                if p.is_file():
                    found[p] = p.stat().st_mtime_ns
        return found

    def written(self) -> list[Path]:
        """Files created or changed under --out since the command started (oldest first)."""
        now = self._files()
        new = [p for p, t in now.items() if self.before.get(p) != t]
        return sorted(new, key=lambda p: now[p])

    def remove_written(self) -> int:
        """Remove the files this command created (not those it changed) and the folders it created
        that are empty afterwards; the number of files removed."""
        n = 0
        for p in self.written():
            if p not in self.before:
                with contextlib.suppress(OSError):
                    p.unlink()
                    n += 1
        if self.out is not None and self.out.is_dir():
            dirs = sorted((d for d in self.out.rglob("*") if d.is_dir()), key=lambda d: -len(d.parts))
            for d in dirs + ([] if self.existed else [self.out]):
                with contextlib.suppress(OSError):
                    d.rmdir()  # only empty ones go
        return n

    def describe(self, files: list[Path]) -> str:
        named = ", ".join(str(p.relative_to(self.out)) for p in files[-MAX_NAMED:])
        more = f" and {len(files) - MAX_NAMED} more" if len(files) > MAX_NAMED else ""
        return f"{len(files)} file(s) under {self.out} ({named}{more})"


def interrupted_line(command: str, message: str, out: OutFiles) -> str:
    """The one line of an interrupted command: its own message (what it kept) or what this wrapper
    knows: the files it wrote before the interruption (possibly incomplete) and how to go on."""
    if message:
        return f"cosim {command}: {message}"
    how = RESUME.get(command, "run the command again to start over")
    files = out.written()
    if not files:
        return f"cosim {command}: interrupted; nothing was written; {how}"
    return (f"cosim {command}: interrupted; it had written {out.describe(files)}, the last possibly incomplete; "
            f"{how}")


def machine_failure_line(command: str, e: OSError, out: OutFiles) -> str:
    """One line for an OSError at run time (a full disk, a folder gone read-only or removed): the
    path, and the files written before it (the last may be incomplete)."""
    text = str(e) if e.filename is not None or not e.strerror else f"{e.strerror}"
    files = out.written()
    tail = f"; written before the failure: {out.describe(files)}, the last may be incomplete" if files else ""
    return f"cosim {command}: error: {text}{tail}"


def sumo_refusal_line(command: str, args, e) -> tuple[str, int]:
    """(one line, exit code) for a SUMO that did not start (``SumoStartError``): SUMO refusing the
    scenario or its options (exit 2, naming the scenario and what SUMO said) or SUMO missing (exit 1)."""
    if not e.refused:
        return f"cosim {command}: error: {' '.join(str(e).split())}", 1
    where = getattr(args, "scenario", None)
    what = f"--scenario {where}" if where else "the SUMO scenario"
    return f"cosim {command}: error: {what}: SUMO refused it: {e.one_line()}", 2


def stdin_is_a_terminal() -> bool:
    try:
        return os.isatty(sys.stdin.fileno())
    except (OSError, ValueError, AttributeError):
        return False


# ---------------------------------------------------------------------------------- resources
WORKER_MEMORY_GIB = 1.0  # one worker process running SUMO (libsumo, the network, the logs): measured 0.4-0.8 GiB
PLAN_MAX_RUNS = 200  # a plan above this many runs, or above PLAN_MAX_S, asks for --yes
PLAN_MAX_S = 7200.0


def _available_memory_gib() -> float | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 2**20
    except (OSError, ValueError, IndexError):
        return None
    return None


def worker_cap() -> tuple[int, str]:
    """(the most worker processes this machine holds, why): its CPUs and its available memory."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    mem = _available_memory_gib()
    by_mem = cpus if mem is None else max(1, int(mem // WORKER_MEMORY_GIB))
    why = f"{cpus} CPU(s)" + ("" if mem is None else f", {mem:.1f} GiB memory available at "
                                                     f"about {WORKER_MEMORY_GIB:g} GiB per worker")
    return max(1, min(cpus, by_mem)), why


def cap_workers(n: int, command: str, option: str = "--workers", say: bool = True):
    """n, or the machine's cap (worker_cap) with one line on stderr saying so; with say=False
    (n capped, a function that prints the line) for a command that says it once its input is accepted."""
    cap, why = worker_cap()
    line = f"cosim {command}: {option} {n} capped at {cap} ({why})" if n > cap else None

    def tell() -> None:
        if line:
            print(line, file=sys.stderr)

    if say:
        tell()
        return min(n, cap)
    return min(n, cap), tell


def _duration(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else (f"{s / 60:.0f} min" if s < 7200 else f"{s / 3600:.1f} h")


def plan(command: str, runs: int, per_run_s: float, workers: int, yes: bool, quiet: bool, basis: str) -> None:
    """Say how many runs a command starts and about how long they take (stdout; nothing with --json
    below the limits), and above PLAN_MAX_RUNS runs or PLAN_MAX_S ask for --yes: on a terminal the
    question is asked, without one (a script, a batch job) the command goes on and says so on stderr."""
    est = runs * per_run_s / max(workers, 1)
    line = (f"plan: {runs} run(s), about {_duration(est)} with {max(workers, 1)} worker(s) "
            f"(about {_duration(per_run_s)} per run: {basis})")
    big = runs > PLAN_MAX_RUNS or est > PLAN_MAX_S
    if not quiet:
        print(line, flush=True)
    if not big or yes:
        return
    limit = f"more than {PLAN_MAX_RUNS} runs or {_duration(PLAN_MAX_S)}"
    if not stdin_is_a_terminal():
        print(f"cosim {command}: {line}; {limit}: going on without a terminal to ask (--yes says so)",
              file=sys.stderr, flush=True)
        return
    print(f"cosim {command}: {line}; {limit}: start? [y/N] ", end="", file=sys.stderr, flush=True)
    answer = sys.stdin.readline().strip().lower()
    if answer not in ("y", "yes"):
        raise ValueError(f"not started: {runs} run(s), about {_duration(est)}; answer y or give --yes "
                         "(or fewer seeds, points or --max-runs)")


def sumo_run_s(warmup: float, T: float) -> tuple[float, str]:
    """(wall s of one SUMO run of T s of control after `warmup` s, how that was estimated): from the
    costs measured on this machine (cosim.costs)."""
    est, basis = costs.estimate_sumo(warmup + T)
    return est, f"{warmup:g} s warm-up + {T:g} s of control; {basis}"
