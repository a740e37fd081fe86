"""Faults injected at exact points (cosim.faults, COSIM_FAULT), for `cosim study` and
`cosim sumo-compare`: the command killed, Ctrl-C, a Dask worker lost, SUMO crashing in a run, a full
disk, two commands on one --out. No sleeps, no polling: each fault strikes where the hook is called,
and every surviving result is compared with the numbers of a run without the fault."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from cosim.cli import main
from cosim.study.cluster import out_lock
from cosim.faults import ENV
from cosim.study.robustness import ResultStore, StudyError, load_study, run_study
from models.fd import Greenshields

from conftest import study_toml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

STUDY = study_toml('faults', 40.0, 40, 'delay', 'delay_s', [0.0, 1.0, 2.0, 4.0, 8.0])
N_RUNS = 5


def cosim(args, fault: str | None = None) -> subprocess.CompletedProcess:
    """`cosim ARGS` in a process of its own (this checkout's code), with the fault injected; Ctrl-C
    reaches its Python handler even where the test runner ignores SIGINT."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    env.pop(ENV, None)
    if fault:
        env[ENV] = fault
    return subprocess.run([sys.executable, "-m", "cosim.cli", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=300, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def numbers(out) -> pd.DataFrame:
    """The stored results of a study without their wall times, by run_id."""
    return ResultStore(out).load().set_index("run_id").sort_index().drop(columns=["wall_s"])


def lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.strip()]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The study file and the numbers of its run without a fault."""
    d = tmp_path_factory.mktemp("study")
    path = d / "faults.toml"
    path.write_text(STUDY)
    run_study(load_study(str(path)), d / "reference", workers=0, progress=False)
    return str(path), numbers(d / "reference")


# ---- cosim study ------------------------------------------------------------------------------
def test_study_killed_after_two_results_resumes_only_the_rest(tmp_path, study):
    path, reference = study
    out = tmp_path / "out"
    r = cosim(["study", path, "--workers", "0", "--out", out, "--json"], fault="kill-after-results=2")
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    before = {p.name: p.stat().st_mtime_ns for p in (out / "results").glob("*.parquet")}
    assert len(before) == 2
    st = load_study(path)
    with pytest.raises(StudyError, match="--resume"):
        run_study(st, out, workers=0, progress=False)
    res = run_study(st, out, workers=0, progress=False, resume=True)  # the killed command left no lock
    assert res["ran"] == N_RUNS - 2 and res["skipped_done"] == 2
    after = {p.name: p.stat().st_mtime_ns for p in (out / "results").glob("*.parquet")}
    assert len(after) == N_RUNS and all(after[k] == v for k, v in before.items())  # not recomputed
    assert not list(out.rglob(".*.tmp"))
    pd.testing.assert_frame_equal(numbers(out), reference, check_like=True)


def test_study_finishes_when_a_worker_dies_with_the_same_numbers(tmp_path, study, monkeypatch):
    path, reference = study
    marker = tmp_path / "worker-died"
    monkeypatch.setenv(ENV, f"worker-exit-once={marker}")
    res = run_study(load_study(path), tmp_path / "out", workers=2, progress=False)
    assert marker.is_file()  # a worker process exited during its first task; Dask ran the task again
    assert res["ran"] == N_RUNS and res["failed"] == 0
    assert len(list((tmp_path / "out" / "results").glob("*.parquet"))) == N_RUNS
    pd.testing.assert_frame_equal(numbers(tmp_path / "out"), reference, check_like=True)


def test_study_disk_full_stops_in_one_line_and_leaves_no_partial_result(tmp_path, study):
    path, reference = study
    out = tmp_path / "out"
    r = cosim(["study", path, "--workers", "0", "--out", out, "--json"], fault="disk-full-after-results=2")
    err = lines(r.stderr)
    assert r.returncode == 1 and len(err) == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert err[0].startswith(f"cosim study: error: {out / 'results'}") and "No space left on device" in err[0]
    assert "--resume" in err[0]
    kept = sorted((out / "results").glob("*.parquet"))
    assert len(kept) == 2 and not list(out.rglob(".*.tmp"))  # the half-written file was removed
    assert all(len(pd.read_parquet(p)) == 1 for p in kept)
    res = run_study(load_study(path), out, workers=0, progress=False, resume=True)
    assert res["ran"] == N_RUNS - 2
    pd.testing.assert_frame_equal(numbers(out), reference, check_like=True)


def test_a_second_study_on_the_same_out_is_refused(tmp_path, study, capsys):
    path, _ = study
    out = tmp_path / "out"
    with out_lock(out):  # as the first command holds it while it runs
        rc = main(["study", path, "--workers", "0", "--out", str(out)])
    err = lines(capsys.readouterr().err)
    assert rc == 2 and len(err) == 1 and f"--out {out}: another command is writing into this folder" in err[0]
    assert not list(out.iterdir())  # nothing written
    assert main(["study", path, "--workers", "0", "--out", str(out), "--json"]) == 0  # the lock went with its holder


@pytest.mark.slow
def test_study_sumo_crash_is_a_failed_run_the_others_finish(tmp_path, monkeypatch):
    path = tmp_path / "sumo.toml"
    path.write_text(study_toml("sumo-crash", 30.0, None, "seeds", "seed", [1, 2], scenario="sumo-ngsim", plant="sumo"))
    monkeypatch.setenv(ENV, "sumo-crash=2")
    res = run_study(load_study(str(path)), tmp_path / "out", workers=1, progress=False)
    df = ResultStore(tmp_path / "out").load().set_index("seed")
    assert res["failed"] == 1 and len(df) == 2
    assert df.loc[1, "status"] == "ok" and df.loc[1, "throughput_veh_h"] > 1000
    assert df.loc[2, "status"] == "failed" and "SumoRunError" in df.loc[2, "error"]
    assert "SUMO crashed" in df.loc[2, "error"]


# ---- cosim sumo-compare -------------------------------------------------------------------------
TIMINGS = ("wall_s", "rtf", "per_step_controller_s")


def cases(out) -> dict:
    """The finished cases of a comparison without their timings, by folder name."""
    return {f.parent.name: {k: v for k, v in json.loads(f.read_text()).items() if k not in TIMINGS}
            for f in sorted(Path(out).glob("runs/*/case.json"))}


@pytest.fixture(scope="module")
def sumo(tmp_path_factory):
    """A design model for the segment, the sumo-compare arguments with it, and the cases of a run
    without a fault (open-loop and pi on seeds 1 and 2, 30 s of control)."""
    d = tmp_path_factory.mktemp("sumo")
    fd = Greenshields(9.4, 0.355)
    cal = d / "cal.json"
    cal.write_text(json.dumps({"format_version": 1, "fd": fd.to_dict(),
                               "equilibrium": {"rho_star": 0.355 * 6.1 / 9.4, "tau": 60.0, "L": 1000.0}}))

    def args(out, controllers="open-loop,pi", workers=1):
        # the four-lane plant: the faults do not depend on it, and it simulates about 4x faster than the default
        return ["sumo-compare", "--controllers", controllers, "--seeds", "1-2", "--duration", "30", "--scenario",
                "sumo-ngsim-idm", "--workers", str(workers), "--calibration", str(cal), "--out", str(out), "--json"]

    assert main(args(d / "reference", workers=2)) == 0
    return args, cases(d / "reference")


@pytest.mark.slow
def test_compare_killed_after_two_results_resumes_only_the_rest(tmp_path, sumo):
    args, reference = sumo
    out = tmp_path / "out"
    r = cosim(args(out), fault="kill-after-results=2")
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    kept = cases(out)
    assert len(kept) >= 2  # its worker may finish one more case before it follows the killed command
    assert main(args(out)) == 0
    rep = json.loads((out / "compare.json").read_text())
    assert rep["reused"] == len(kept) and rep["ran"] == 4 - len(kept) and not rep["errors"]
    assert cases(out) == reference


@pytest.mark.slow
def test_compare_ctrl_c_keeps_finished_runs(tmp_path, sumo):
    args, _ = sumo
    out = tmp_path / "out"
    r = cosim(args(out), fault="sigint-after-results=1")
    kept = len(cases(out))
    assert r.returncode == 130, r.stderr[-2000:]
    err = lines(r.stderr)
    assert err[-1].startswith("interrupted: kept ") and f"kept {kept} of 4" in err[-1], r.stderr[-2000:]
    assert "Traceback" not in r.stderr and kept >= 1
    rep = json.loads(r.stdout)
    assert rep["interrupted"] and sum(e["runs"] for e in rep["table"]) == kept


@pytest.mark.slow
def test_compare_finishes_when_a_worker_dies_with_the_same_numbers(tmp_path, sumo, monkeypatch):
    args, reference = sumo
    marker = tmp_path / "worker-died"
    monkeypatch.setenv(ENV, f"worker-exit-once={marker}")
    assert main(args(tmp_path / "out", controllers="open-loop", workers=2)) == 0
    assert marker.is_file()
    assert cases(tmp_path / "out") == {k: v for k, v in reference.items() if k.startswith("open-loop")}


@pytest.mark.slow
def test_compare_sumo_crash_is_a_failed_run_the_others_finish(tmp_path, sumo, monkeypatch, capsys):
    args, reference = sumo
    monkeypatch.setenv(ENV, "sumo-crash=2")
    out = tmp_path / "out"
    assert main(args(out, controllers="open-loop")) == 1
    err = lines(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("cosim sumo-compare: open-loop seed 2 failed: SumoRunError: ")
    assert "SUMO crashed" in err[0]
    assert cases(out) == {"open-loop_seed1": reference["open-loop_seed1"]}  # nothing of the crashed run is trusted


@pytest.mark.slow
def test_compare_disk_full_reports_the_runs_and_leaves_no_partial_case(tmp_path, sumo, monkeypatch, capsys):
    args, reference = sumo
    monkeypatch.setenv(ENV, "disk-full-after-results=1")  # in the one worker: its second case.json
    out = tmp_path / "out"
    assert main(args(out, controllers="open-loop")) == 1
    err = lines(capsys.readouterr().err)
    assert len(err) == 1 and "failed: OSError: [Errno 28] No space left on device" in err[0], err
    assert str(out / "runs") in err[0] and "Traceback" not in "".join(err)
    assert len(cases(out)) == 1 and not list(out.rglob(".*.tmp"))
    monkeypatch.delenv(ENV)
    assert main(args(out, controllers="open-loop")) == 0
    assert cases(out) == {k: v for k, v in reference.items() if k.startswith("open-loop")}


@pytest.mark.slow
def test_a_second_compare_on_the_same_out_is_refused(tmp_path, sumo, capsys):
    args, _ = sumo
    out = tmp_path / "out"
    with out_lock(out):
        rc = main(args(out))
    err = lines(capsys.readouterr().err)
    assert rc == 2 and len(err) == 1 and f"--out {out}: another command is writing into this folder" in err[0]
    assert not list(out.iterdir())


# ---- a --scheduler that is not a Dask scheduler ----------------------------------------------------
class _LoopbackServer:
    """A TCP server on 127.0.0.1 in a thread: it accepts up to `limit` connections and either stays
    silent (reads, never answers) or answers each like an HTTP server; bounded, closed by the test."""

    def __init__(self, mode: str, limit: int = 4):
        import socket
        import threading

        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.mode, self.limit, self.stop, self.held = mode, limit, threading.Event(), []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    @property
    def address(self) -> str:
        return f"tcp://127.0.0.1:{self.sock.getsockname()[1]}"

    def _serve(self) -> None:
        import socket

        for _ in range(200):  # at most 40 s, ended early by close()
            if self.stop.is_set() or len(self.held) >= self.limit:
                break
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            self.held.append(conn)
            if self.mode == "http":
                conn.sendall(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")

    def close(self) -> None:
        self.stop.set()
        self.thread.join(timeout=5)
        for c in self.held:
            c.close()
        self.sock.close()


@pytest.mark.parametrize("mode, needle", [("silent", "sends nothing"), ("http", "does not speak Dask's protocol")])
@pytest.mark.parametrize("command", ["study", "sumo-compare"])
def test_a_scheduler_that_is_not_dask_is_one_line_within_the_timeout(tmp_path, study, capsys, mode, needle, command):
    import time

    from cosim.study.cluster import SCHEDULER_TIMEOUT_S

    server = _LoopbackServer(mode)
    address = server.address
    out = tmp_path / "out"
    args = ([study[0]] if command == "study" else ["--controllers", "open-loop", "--seeds", "1-2", "--duration", "30"])
    t0 = time.monotonic()
    try:
        rc = main([command, *args, "--scheduler", address, "--out", str(out)])
    finally:
        server.close()
    took = time.monotonic() - t0
    err = lines(capsys.readouterr().err)
    assert rc == 2 and len(err) == 1, err
    assert err[0].startswith(f"cosim {command}: error: --scheduler {address}") and needle in err[0]
    assert took < SCHEDULER_TIMEOUT_S + 10
    assert not out.exists()  # refused before anything is written: no folder either


# ---- resource guards ------------------------------------------------------------------------------
def test_workers_are_capped_and_a_big_plan_goes_on_without_a_terminal_saying_so(capsys, monkeypatch):
    import cosim.cli.guard as guard

    cap, _ = guard.worker_cap()
    assert guard.cap_workers(cap + 1000, "study") == cap
    assert f"--workers {cap + 1000} capped at {cap}" in capsys.readouterr().err
    monkeypatch.setattr(guard, "stdin_is_a_terminal", lambda: False)
    guard.plan("sumo-compare", 5000, 10.0, 2, yes=False, quiet=True, basis="test")
    err = lines(capsys.readouterr().err)
    assert len(err) == 1 and "5000 run(s)" in err[0] and "going on without a terminal" in err[0]
    guard.plan("sumo-compare", 5000, 10.0, 2, yes=True, quiet=True, basis="test")
    assert capsys.readouterr().err == ""
    monkeypatch.setattr(guard, "stdin_is_a_terminal", lambda: True)
    monkeypatch.setattr(sys, "stdin", __import__("io").StringIO("n\n"))
    with pytest.raises(ValueError, match="not started: 5000 run"):
        guard.plan("sumo-compare", 5000, 10.0, 2, yes=False, quiet=True, basis="test")


# ---- SIGTERM in a PDE run and in `cosim train` --------------------------------------------------
def test_pde_sigterm_keeps_the_completed_periods_and_names_them(tmp_path):
    """SIGTERM (sent by the process to itself after the 50th control period) on a long PDE run: exit 130,
    one line naming the two files of the completed periods, written with complete: false."""
    out = tmp_path / "pde"
    p = cosim(["pde", "--T", "100000", "--out", out], fault="sigterm-after-steps=50")
    assert p.returncode == 130, p.stderr[-2000:]
    assert "Traceback" not in p.stderr and len(lines(p.stderr)) == 1, p.stderr
    npz, js = out / "paper-nominal_nonlinear_backstepping.npz", out / "paper-nominal_nonlinear_backstepping.json"
    line = lines(p.stderr)[0]
    assert line.startswith("cosim pde: interrupted at t = ") and "of 100000 s" in line
    assert str(npz) in line and str(js) in line and "complete: false" in line
    d = json.loads(js.read_text())
    assert d["complete"] is False
    assert sorted(q.name for q in out.iterdir()) == [js.name, npz.name]  # no plot of a run that did not end


def test_pde_sigterm_without_out_says_nothing_was_kept():
    p = cosim(["pde", "--T", "100000"], fault="sigterm-after-steps=5")
    assert p.returncode == 130 and len(lines(p.stderr)) == 1, p.stderr
    assert "nothing was kept (no --out)" in lines(p.stderr)[0] and p.stdout == ""


def test_train_dataset_sigterm_keeps_finished_chunks_and_a_rerun_goes_on(tmp_path):
    """`cosim train dataset` stopped by SIGTERM after its first chunk: exit 130, one line naming the
    chunks kept and their folder; the rerun skips them and stops after one more."""
    d = tmp_path / "datasets"
    args = ["train", "dataset", "--data-dir", d, "--workers", "1", "--no-progress"]
    for kept in (1, 2):
        p = cosim(args, fault="sigterm-after-steps=1")
        assert p.returncode == 130, p.stderr[-2000:]
        assert "Traceback" not in p.stderr and len(lines(p.stderr)) == 1, p.stderr
        parts = d / "box-train.parts"
        assert lines(p.stderr)[0] == (f"cosim train: interrupted; kept {kept} finished chunk(s) of box-train in {parts}; "
                                      "rerun the same command: what was kept is reused")
        assert sorted(q.name for q in parts.glob("chunk_*")) == [f"chunk_{c:05d}.npz" for c in range(kept)]
    assert not list(d.rglob("*.tmp.npz"))


def test_train_interrupted_names_the_ppo_checkpoint_and_resume(tmp_path):
    """The line of an interrupted PPO training names its last checkpoint and --resume (the message
    itself: a PPO run is too long for the suite)."""
    from types import SimpleNamespace

    from cosim.cli.train import interrupted_message

    out = tmp_path / "ppo.pt"
    ckpt = tmp_path / "ppo.ckpt"
    ckpt.mkdir()
    (ckpt / "last.zip").write_bytes(b"x")
    (ckpt / "last.tmp.zip").write_bytes(b"half")
    args = SimpleNamespace(target="ppo-arz", data_dir=str(tmp_path / "none"), out=str(out), install=False)
    msg = interrupted_message(args)
    assert f"kept the training checkpoint {ckpt / 'last.zip'}" in msg
    assert f"continue with `cosim train ppo-arz --resume --out {out}`" in msg
    assert not (ckpt / "last.tmp.zip").exists()
    args = SimpleNamespace(target="no-kernels", data_dir=str(tmp_path / "none"), out=None, install=False)
    assert interrupted_message(args).startswith("interrupted; nothing was kept; rerun the same command")
