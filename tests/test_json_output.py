"""Every `cosim` command's --json prints exactly one strict JSON object: no NaN, no Infinity.

The commands are read from the argparse parser (``cosim.cli.build_parser``), so a command added
without a row in ``CASES`` fails ``test_every_command_has_a_case``, naming it. Each case runs the
command as a user does (``python -m cosim.cli``, in a child process: stdout is exactly what the
command prints) at its smallest valid size, with its files in a temporary folder, and parses stdout
with a parser that refuses NaN and the infinities; the JSON files the run wrote are parsed the same
way. Cases above about 10 s are marked slow.

One command is tested at the function level instead: ``main`` (no --json; it writes main.json) runs
every SUMO controller over at least 2 seeds and every PDE controller on both plants, minutes even at
its smallest size, so ``test_main_writes_strict_main_json`` runs ``cmd_main`` with the comparisons
replaced by reports that hold NaN and infinities, and parses the main.json it writes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from sumo_marks import needs_sumo

FAST = "sumo-ngsim-idm"

import cosim.cli as cli
from cosim.study.sumo_compare import aggregate
from models.jsonio import dumps, to_jsonable, write_json

from conftest import strict_json, study_toml  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
I80 = ROOT / "data" / "ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"
STUDY = study_toml('json', 20.0, 20, 'tau', 'tau_factor', [1.0])


def _grid(d: Path) -> str:
    (d / "grid.toml").write_text("[grid]\nr_max_veh_h = [900]\n")
    return str(d / "grid.toml")


def _study(d: Path) -> str:
    (d / "json.toml").write_text(STUDY)
    return str(d / "json.toml")


# command -> (argv after the command, given the temporary folder; marks). ``None``: tested elsewhere.
CASES = {
    "pde": (lambda d: ["--T", "20", "--nx", "20", "--json", "--out", str(d / "o")], ()),
    "compare": (lambda d: ["--controllers", "backstepping,open-loop", "--T", "20", "--nx", "20", "--json",
                           "--out", str(d / "o")], ()),
    "kernels": (lambda d: ["--method", "closed-form", "--n", "20", "--json", "--out", str(d / "o")], ()),
    "bench": None,  # tests/test_cli.py test_bench_runner_quick (one quick bench: about 1 min)
    "list": (lambda d: ["--json"], ()),
    "main": None,  # test_main_writes_strict_main_json
    "calibrate": (lambda d: [str(I80), "--lanes", "1-6", "--no-plots", "--json", "--out", str(d / "o")],
                  (pytest.mark.skipif(not I80.exists(), reason=f"shipped NGSIM I-80 file missing at {I80}"),)),
    "train": (lambda d: ["evaluate", "--json", "--out", str(d / "o" / "evaluation.json"),
                         "--report-dir", str(d / "report")], (pytest.mark.slow,)),
    # the SUMO commands' output form on the four-lane plant: about 4x faster to simulate than the default
    "sumo": (lambda d: ["--duration", "60", "--scenario", FAST, "--json", "--out", str(d / "o")], (needs_sumo,)),
    "sumo-compare": (lambda d: ["--controllers", "open-loop,pi", "--seeds", "1", "--duration", "60", "--workers", "1",
                                "--scenario", FAST, "--json", "--out", str(d / "o")], (needs_sumo, pytest.mark.slow)),
    "sumo-frontier": (lambda d: ["--grid", _grid(d), "--controller", "pi", "--seeds", "1-2", "--duration", "60",
                                 "--workers", "1", "--scenario", FAST, "--json", "--out", str(d / "o")],
                      (needs_sumo, pytest.mark.slow)),
    "sumo-calibrate": (lambda d: ["--duration", "300", "--scenario", FAST, "--json", "--out", str(d / "o")], (needs_sumo,)),
    "sumo-identify": (lambda d: ["--seeds", "1", "--scenario", FAST, "--json", "--out", str(d / "o")],
                      (needs_sumo, pytest.mark.slow)),
    "sumo-realism": (lambda d: ["--seed", "0", "--duration", "200", "--scenario", FAST, "--json", "--out", str(d / "o")], (needs_sumo,)),
    "sumo-drivers": (lambda d: ["--model", "idm", "--json", "--out", str(d / "o")], (needs_sumo, pytest.mark.slow)),
    "study": (lambda d: [_study(d), "--workers", "0", "--json", "--out", str(d / "o")], ()),
}


def _commands() -> list[str]:
    sub = next(a for a in cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


COMMANDS = _commands()


def test_every_command_has_a_case():
    missing = [c for c in COMMANDS if c not in CASES]
    assert missing == [], f"commands without a --json case in tests/test_json_output.py CASES: {', '.join(missing)}"


def _params():
    for name, case in CASES.items():
        if case is None:
            continue
        marks = case[1]
        if name not in COMMANDS:  # a command another branch adds: its case runs once the parser has it
            marks = (*marks, pytest.mark.skip(reason=f"no `cosim {name}` in this parser"))
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("command", list(_params()))
def test_json_is_one_strict_object(command, tmp_path):
    argv = [command, *CASES[command][0](tmp_path)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-m", "cosim.cli", *argv], cwd=tmp_path, env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, f"cosim {' '.join(argv)}: exit {r.returncode}\n{r.stderr[-3000:]}"
    obj = strict_json(r.stdout)  # one JSON value and nothing else on stdout (json.loads refuses trailing text)
    assert isinstance(obj, dict), type(obj).__name__
    for f in sorted(tmp_path.rglob("*.json")):  # and every JSON file it wrote
        try:
            strict_json(f.read_text())
        except ValueError as e:
            raise AssertionError(f"cosim {command} wrote {f.relative_to(tmp_path)}, not strict JSON: {e}") from None


def test_main_writes_strict_main_json(tmp_path, monkeypatch):
    """``cosim main``'s report file, with the SUMO and PDE comparisons replaced (minutes in reality)."""
    sumo_rep = {"errors": {}, "table": [{"controller": "pi", "speed_std": {"mean": math.nan, "std": math.inf}}]}
    pde_rep = {"scenario": "paper-nominal", "rows": [{"controller": "pi", "convergence_time_s": None,
                                                      "rel_norm_final": np.float64("nan"), "fuel_pct": -np.inf}]}
    monkeypatch.setattr(cli, "compare", lambda *a, **k: sumo_rep)
    monkeypatch.setattr(cli, "write_report", lambda rep, out: Path(out) / "report.md")
    monkeypatch.setattr(cli, "format_paired_table", lambda rep: "paired")
    monkeypatch.setattr(cli, "format_table", lambda rep: "table")
    monkeypatch.setattr(cli, "compare_runs", lambda sc, names, **k: ([], pde_rep))
    monkeypatch.setattr(cli, "_compare_table", lambda rep: "pde table")
    monkeypatch.setattr(cli.plots, "comparison", lambda results, path: path)
    monkeypatch.setattr(cli.plots, "comparison_fields", lambda results, path: path)
    assert cli.main(["main", "--seeds", "2", "--duration", "60", "--out", str(tmp_path / "m")]) == 0
    d = strict_json((tmp_path / "m" / "main.json").read_text())
    assert d["sumo"]["table"][0]["speed_std"] == {"mean": None, "std": None}
    assert d["nonlinear"]["rows"][0]["rel_norm_final"] is None and d["linear"]["rows"][0]["fuel_pct"] is None


@dataclass
class _Point:
    a: float
    b: tuple


def test_the_encoder():
    obj = {"nan": math.nan, "inf": -math.inf, "f": 0.1, "f64": np.float64(1 / 3), "f32": np.float32(0.1),
           "i": np.int64(7), "b": np.bool_(True), "arr": np.array([1.0, np.nan, np.inf]), "t": (1, (2, 3)),
           "p": Path("a/b"), "dc": _Point(math.nan, (1,)), 2: "int key", np.int32(3): "numpy key", None: 0}
    got = to_jsonable(obj)
    assert got == {"nan": None, "inf": None, "f": 0.1, "f64": 1 / 3, "f32": float(np.float32(0.1)), "i": 7, "b": True,
                   "arr": [1.0, None, None], "t": [1, [2, 3]], "p": "a/b", "dc": {"a": None, "b": [1]},
                   "2": "int key", "3": "numpy key", "null": 0}
    assert type(got["i"]) is int and type(got["b"]) is bool and type(got["f64"]) is float
    text = dumps(obj)
    assert strict_json(text) == got
    finite = {"x": [0.1, 1e-300, 2.5e17, -0.0, 1 / 3], "y": 12}
    assert dumps(finite, indent=1) == json.dumps(finite, indent=1)  # finite numbers print as json prints them
    with pytest.raises(TypeError, match="object has no JSON form"):
        dumps({"x": object()})


def test_write_json_is_atomic_andstrict_json(tmp_path):
    p = tmp_path / "r.json"
    p.write_text("old")
    assert write_json(p, {"v": math.nan}, indent=1) == p
    assert p.read_text() == '{\n "v": null\n}\n'
    with pytest.raises(TypeError):
        write_json(p, {"v": object()})
    assert strict_json(p.read_text()) == {"v": None}  # a failed write leaves the file as it was
    assert [f.name for f in tmp_path.iterdir()] == ["r.json"]  # and no temporary file behind


def test_sumo_compare_table_reads_null_as_nan():
    """A reused case.json holds null where the run's summary held NaN: the table skips it as it skips NaN."""
    rows = [{"controller": "pi", "seed": 1, "wave_amplitude_kmh": None, "speed_std": 2.0, "tracking": {"rms": None}},
            {"controller": "pi", "seed": 2, "wave_amplitude_kmh": 4.0, "speed_std": math.nan, "tracking": {}}]
    (entry,) = aggregate(rows, ["pi"])
    assert entry["wave_amplitude_kmh"] == {"mean": 4.0, "std": 0.0}
    assert entry["speed_std"]["mean"] == pytest.approx(7.2)
    assert math.isnan(entry["tracking_rms_veh_h"]["mean"]) and math.isnan(entry["ttt_net_veh_h"]["mean"])
