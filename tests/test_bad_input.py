"""The bad-input suite: every command of `cosim --help` given malformed input.

Each case asserts: exit code 2; exactly one non-empty line on stderr, naming the input (a substring
the case states: the option, the file or the key); no "Traceback"; nothing on stdout; and, where the
case passes --out, nothing written there (no file under it afterwards: absent, or at most empty folders). The cases are
data (tables below), run in this process through ``cosim.cli.main``; a few run in a subprocess to show
that no traceback reaches the terminal. A case that would start real work (a SUMO run, a training, a
long simulation) is stopped by an alarm after CASE_LIMIT_S and fails.
"""

from __future__ import annotations

import gzip
import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cosim.cli import main

ROOT = Path(__file__).resolve().parents[1]
WEIGHTS = ROOT / "models" / "weights"
CASE_LIMIT_S = int(os.environ.get("BAD_INPUT_LIMIT_S", "60")) # a refusal takes well under a second (the unreachable scheduler: 5 s)
UNREACHABLE = "tcp://127.0.0.1:9"  # the discard port: nothing listens there


# ------------------------------------------------------------------------------ input files
def _fd():
    from models.fd import ThreeParameter

    return ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)


def _calibration(**change) -> str:
    d = {"format_version": 1, "fd": _fd().to_dict(), "equilibrium": {"rho_star": 0.32}}
    for k, v in change.items():
        if k in ("tau", "L", "rho_star"):
            d["equilibrium"][k] = v
        else:
            d[k] = v
    return json.dumps(d)


def _aggregated_rows(n=200, seed=3):
    """(density veh/km, flow veh/h, speed km/h) rows on the paper's diagram, q = k v exactly."""
    rng = np.random.default_rng(seed)
    k = rng.uniform(0.04, 0.64, n)  # veh/m, below rho_m = 0.8
    q = _fd().Q(k)
    return k * 1e3, q * 3600.0, q / k * 3.6


def _make_files(d: Path) -> dict[str, str]:
    f: dict[str, Path] = {}
    rng = np.random.default_rng(12)

    def put(name: str, data: bytes | str) -> None:
        p = d / name
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
        f[name.split(".")[0]] = p

    f["missing"] = d / "missing.json"
    f["dir"] = d / "a_dir.json"
    f["dir"].mkdir()
    put("afile.txt", "a plain file\n")
    put("random.bin", rng.bytes(4096))
    put("randomjson.json", rng.bytes(2048))
    put("empty.csv", b"")
    k, q, v = _aggregated_rows()
    table = "density,flow,speed\n" + "".join(f"{a:.4f},{b:.3f},{c:.4f}\n" for a, b, c in zip(k, q, v))
    put("agg.csv", table)
    put("aggtrunc.csv.gz", gzip.compress(("density,flow,speed\n" + table.split("\n", 1)[1] * 50).encode())[:3000])
    put("aggcols.csv", "occupancy,volume\n" + "".join(f"{a:.3f},{b:.1f}\n" for a, b in zip(k, q)))
    put("aggnonnum.csv", "density,flow\n20,1000\n30,lots\n40,1500\n")
    put("aggneg.csv", "density,flow\n20,1000\n-30,1200\n40,1500\n")
    put("aggheader.csv", "".join(f"{a:.4f},{b:.3f}\n" for a, b in zip(k, q)))
    put("aggabove.csv", "density,flow\n" + "".join(f"{a:.4f},{b:.3f}\n" for a, b in zip(k, q)) + "850,100\n900,40\n")
    put("aggallabove.csv", "density,flow\n" + "".join(f"{900 + i},{50 + i}\n" for i in range(20)))
    put("aggfree.csv", "density,flow\n" + "".join(f"{5 + i * 0.2:.2f},{(5 + i * 0.2) * 100:.1f}\n" for i in range(50)))
    # trajectories: NGSIM native columns
    put("trajbad.csv", "Vehicle_ID,Frame_ID,Local_Y,v_Vel\n1,1,100,30\n1,2,oops,30\n")
    put("trajcols.csv", "car,frame,pos\n1,1,100\n1,2,103\n")
    i80 = ROOT / "data" / "ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"
    put("trajtrunc.csv.gz", i80.read_bytes()[:30000])
    put("gzbin.csv.gz", gzip.compress(rng.bytes(4000)))
    # calibration results (PDE --scenario, SUMO --calibration)
    put("cal_ok.json", _calibration())
    put("cal_tau0.json", _calibration(tau=0))
    put("cal_L0.json", _calibration(L=0))
    put("cal_taustr.json", _calibration(tau="sixty"))
    put("cal_rhostr.json", _calibration(rho_star="dense"))
    put("cal_fv99.json", _calibration(format_version=99))
    put("cal_nofv.json", _calibration(format_version=None))
    put("cal_trunc.json", _calibration()[:60])
    put("cal_list.json", "[1, 2, 3]")
    put("cal_free.json", _calibration(rho_star=0.05))
    put("cal_nan.json", _calibration(tau=float("nan")).replace("NaN", "NaN"))
    # initial-condition files
    x = np.linspace(0, 500, 50)
    buf = d / "ic_ok.npz"
    np.savez(buf, x=x, rho=np.full(50, 0.12), v=np.full(50, 10.0))
    put("ic_trunc.npz", buf.read_bytes()[:200])
    np.savez(d / "ic_noarr.npz", x=x, rho=np.full(50, 0.12))
    np.savez(d / "ic_nan.npz", x=x, rho=np.r_[np.full(49, 0.12), np.nan], v=np.full(50, 10.0))
    np.savez(d / "ic_jam.npz", x=x, rho=np.full(50, 0.5), v=np.full(50, 1.0))
    np.savez(d / "ic_neg.npz", x=x, rho=np.full(50, -0.1), v=np.full(50, 10.0))
    np.savez(d / "ic_beyond.npz", x=np.linspace(0, 900, 50), rho=np.full(50, 0.12), v=np.full(50, 10.0))
    for n in ("ic_noarr", "ic_nan", "ic_jam", "ic_neg", "ic_beyond"):
        f[n] = d / f"{n}.npz"
    # weights
    put("w_random.pt", rng.bytes(5000))
    put("w_trunc.pt", (WEIGHTS / "no_kernels.pt").read_bytes()[:8000])
    put("w_json.pt", json.dumps({"kind": "kernel-deeponet"}))
    # study files
    base = ('[study]\nname = "bad"\nseed = 0\nnx = 100\nhorizon = "2tF"\n[defaults]\nics = ["stop-and-go"]\n'
            'plants = ["linear"]\ncontrollers = ["backstepping"]\n')
    put("study_syntax.toml", base + "[[sweep]\nname = 'x'\n")
    put("study_scen.toml", base + '[[sweep]]\nname = "a"\nscenarios = ["atlantis"]\n')
    put("study_ctrl.toml", base.replace('"backstepping"', '"mpc"') + '[[sweep]]\nname = "a"\nscenarios = ["paper-nominal"]\n')
    put("study_seed.toml", base.replace("seed = 0", 'seed = "zero"') + '[[sweep]]\nname = "a"\nscenarios = ["paper-nominal"]\n')
    put("study_cal.toml", base + '[[sweep]]\nname = "a"\nscenarios = ["cal_tau0.json"]\n')
    put("study_calfv.toml", base + '[[sweep]]\nname = "a"\nscenarios = ["cal_fv99.json"]\n')
    put("study_plant.toml", base.replace('"linear"', '"quantum"') + '[[sweep]]\nname = "a"\nscenarios = ["paper-nominal"]\n')
    put("study_key.toml", base + '[[sweep]]\nname = "a"\nscenarios = ["paper-nominal"]\nspeed_of_light = [1]\n')
    put("study_box.toml", base + '[[sweep]]\nname = "a"\nscenarios = ["box:0"]\n')
    put("study_empty.toml", "")
    sweep = '[[sweep]]\nname = "a"\nscenarios = ["paper-nominal"]\n'
    put("study_nx.toml", base.replace("nx = 100", "nx = 3") + sweep)
    put("study_horizon.toml", base.replace('horizon = "2tF"', 'horizon = "soon"') + sweep)
    put("study_axis.toml", base + sweep + 'q_max_veh_h = ["lots"]\n')
    put("study_table.toml", base + sweep + "[extra]\nx = 1\n")
    put("study_nosweep.toml", base)
    # SUMO frontier grids
    put("grid_syntax.toml", "[grid\nr_max_veh_h = [540]\n")
    put("grid_knob.toml", "[grid]\nwarp_factor = [9]\n")
    put("grid_str.toml", '[grid]\nr_max_veh_h = ["fast"]\n')
    put("grid_range.toml", "[grid]\nr_max_veh_h = [1e9]\n")
    put("grid_none.toml", "[other]\nx = 1\n")
    put("grid_dup.toml", "[grid]\ndt_s = [10, 10]\n")
    put("grid_bad.json", '{"grid": {"dt_s": [10,')
    # SUMO scenario files
    put("sumo_noconfig.json", json.dumps({"name": "x"}))
    put("sumo_badcfg.json", json.dumps({"name": "x", "config": {"warmup": -5}}))
    put("sumo_unknown.json", json.dumps({"name": "x", "config": {"flux_capacitor": 1}}))
    put("sumo_str.json", json.dumps({"name": "x", "config": {"warmup": "long"}}))
    put("sumo_list.json", json.dumps([1, 2]))
    for name, cfg in SUMO_STRICT.items():
        put(f"{name}.json", json.dumps({"name": name, "config": cfg}))
    for name, (key, value) in CAL_STRICT.items():
        put(f"{name}.json", _calibration_with(key, value))
    for name, text in STUDY_STRICT.items():
        put(f"{name}.toml", base.replace('horizon = "2tF"', text) + sweep)
    for name, text in GRID_STRICT.items():
        put(f"{name}.toml", "[grid]\n" + text + "\n")
    return {k: str(v) for k, v in f.items()}


def _car(**kw) -> dict:
    return {"demand": {"mix": {"car": kw}}}


# SUMO scenario files SUMO would reject, or run with a silently ignored or absurd value: (config, needle)
SUMO_STRICT = {
    "sumo_cfm": _car(carFollowModel="Bogus"), "sumo_lcm": _car(laneChangeModel="LC9"),
    "sumo_sf": _car(speedFactor="normc(1,0.1"), "sumo_sfword": _car(speedFactor="fast"),
    "sumo_cfkey": _car(cf_params=[["cc99", 1.0]]), "sumo_cfidm": _car(carFollowModel="IDM", cf_params=[["cc2", 8.0]]),
    "sumo_cfown": _car(cf_params=[["accel", 2.0]]), "sumo_cfbool": _car(cf_params=[["cc2", True]]),
    "sumo_cfshape": _car(cf_params={"cc2": 8.0}), "sumo_cfnan": _car(cf_params=[["cc2", float("nan")]]),
    "sumo_speed": _car(maxSpeed=1000.0), "sumo_speedkmh": _car(maxSpeed=120.0), "sumo_len": _car(length=0.0),
    "sumo_len500": _car(length=500.0), "sumo_accel": _car(accel=50.0), "sumo_decel": _car(decel=-1.0),
    "sumo_tau": _car(tau=100.0), "sumo_gap": _car(minGap=100.0), "sumo_boolspeed": _car(maxSpeed=True),
    "sumo_strspeed": _car(maxSpeed="fast"), "sumo_truck": {"demand": {"mix": {"truck": {"maxSpeed": 90.0}}}},
    "sumo_vkey": _car(speed_limit=30.0), "sumo_boolwarm": {"warmup": True},
}
SUMO_STRICT_NEEDLES = {
    "sumo_cfm": "carFollowModel 'Bogus'", "sumo_lcm": "laneChangeModel 'LC9'", "sumo_sf": "speedFactor 'normc(1,0.1'",
    "sumo_sfword": "speedFactor 'fast'", "sumo_cfkey": "cf_params 'cc99'", "sumo_cfidm": "cf_params 'cc2' is not a parameter of carFollowModel IDM",
    "sumo_cfown": "a vType key of its own", "sumo_cfbool": "cf_params", "sumo_cfshape": "cf_params",
    "sumo_cfnan": "cf_params", "sumo_speed": "maxSpeed = 1000.0 is outside (0, 70]", "sumo_speedkmh": "maxSpeed = 120.0",
    "sumo_len": "length = 0.0", "sumo_len500": "length = 500.0", "sumo_accel": "accel = 50.0",
    "sumo_decel": "decel = -1.0", "sumo_tau": "tau = 100.0", "sumo_gap": "minGap = 100.0",
    "sumo_boolspeed": "maxSpeed = True must be a number", "sumo_strspeed": "maxSpeed = 'fast' must be a number",
    "sumo_truck": "maxSpeed = 90.0", "sumo_vkey": "speed_limit", "sumo_boolwarm": "warmup = True must be a number",
}


def _calibration_with(key: str, value) -> str:
    d = json.loads(_calibration())
    where, _, k = key.rpartition(".")
    (d[where] if where else d)[k] = value
    return json.dumps(d)


# calibration results with a mistyped key or a boolean number: (key, value)
CAL_STRICT = {"cal_Tau": ("equilibrium.Tau", 30.0), "cal_top": ("equlibrium", {}), "cal_fdkey": ("fd.Zeta", 1.0),
              "cal_fdbool": ("fd.p", True), "cal_fdstr": ("fd.rho_m", "0.8"), "cal_taubool": ("equilibrium.tau", True),
              "cal_Lbool": ("equilibrium.L", False)}
CAL_STRICT_NEEDLES = {"cal_Tau": "'Tau'", "cal_top": "'equlibrium'", "cal_fdkey": "'Zeta'", "cal_fdbool": "fd.p = True",
                      "cal_fdstr": "fd.rho_m = '0.8'", "cal_taubool": "equilibrium.tau = True", "cal_Lbool": "equilibrium.L = False"}
# study horizons that are not finite or absurd
STUDY_STRICT = {"study_hinf": "horizon = inf", "study_hnan": "horizon = nan", "study_h1e9": "horizon = 1e9",
                "study_hneg": "horizon = -inf", "study_hbool": "horizon = true", "study_htf": 'horizon = "1e6tF"',
                "study_htfinf": 'horizon = "inftF"'}
# frontier grids with a boolean or a non-finite value
GRID_STRICT = {"grid_bool": "r_max_veh_h = [true]", "grid_inf": "r_max_veh_h = [inf]", "grid_nan": "dt_s = [nan]",
               "grid_empty": "r_max_veh_h = []"}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return _make_files(tmp_path_factory.mktemp("bad_input"))


# ------------------------------------------------------------------------------ the cases
CASES: list[tuple[str, str, str]] = []  # (id, argv with {placeholders}, substring the line must hold)


def case(cmd: str, args: str, needle: str | None = None, cid: str | None = None) -> None:
    """One case: `cosim CMD ARGS` is refused naming NEEDLE (default: the first option in ARGS)."""
    toks = shlex.split(args)
    if needle is None:
        needle = next((t.split("=")[0] for t in toks if t.startswith("--")), toks[0] if toks else cmd)
    name = (cid or f"{cmd}-" + "_".join(toks)).replace("{", "").replace("}", "")
    CASES.append((name, f"{cmd} {args}".strip(), needle))


def values(cmd: str, option: str, vals, extra: str = "", needle: str | None = None) -> None:
    """One case per value of one option (out of range, non-finite, non-numeric)."""
    for v in vals:
        case(cmd, f"{option} {shlex.quote(str(v))} {extra}".strip(), needle or option, cid=f"{cmd}-{option}={v}{'-' + extra.replace(' ', '_') if extra else ''}")


NONFINITE = ("inf", "-inf", "nan")
NONNUM = ("abc", "1,5")

# --- PDE commands: pde, compare (same scenario options), kernels
for cmd in ("pde", "compare"):
    short = "--T 20" if cmd == "pde" else "--T 20 --controllers backstepping"
    values(cmd, "--T", ("0", "-5", *NONFINITE, *NONNUM, "1e7"))
    values(cmd, "--dt", ("0", "-1", *NONFINITE, "abc", "100"), extra="--T 20")
    values(cmd, "--nx", ("3", "0", "-10", "100000", "abc", "1.5"), extra="--T 20")
    values(cmd, "--q-min", ("-3", "nan", "abc"), extra="--T 20")
    values(cmd, "--q-max", ("-1", "nan", "abc"), extra="--T 20")
    case(cmd, f"--q-min 3000 --q-max 2000 {short}", "--q-min 3000 veh/h must be below --q-max 2000 veh/h")
    case(cmd, f"--q-min 2000 --q-max 2000 {short}", "--q-min 2000 veh/h must be below --q-max 2000 veh/h")
    values(cmd, "--N", ("0", "-1", "1", "100000", "abc"), extra=short)
    case(cmd, f"--scenario nowhere {short}", "nowhere")
    case(cmd, f"--scenario {{missing}} {short}", "missing.json", cid=f"{cmd}-scenario-missing-json")
    case(cmd, f"--scenario {{dir}} {short}", "a_dir.json", cid=f"{cmd}-scenario-directory")
    case(cmd, f"--scenario {{randomjson}} {short}", "randomjson.json", cid=f"{cmd}-scenario-random-bytes")
    for cal, needle in (("cal_tau0", "equilibrium.tau = 0"), ("cal_L0", "equilibrium.L = 0"),
                        ("cal_taustr", "equilibrium.tau = 'sixty'"), ("cal_rhostr", "rho_star"),
                        ("cal_fv99", "format_version 99"), ("cal_nofv", "format_version None"),
                        ("cal_trunc", "cal_trunc.json"), ("cal_list", "cal_list.json"),
                        ("cal_free", "free flow"), ("cal_nan", "equilibrium.tau")):
        case(cmd, f"--scenario {{{cal}}} {short}", needle, cid=f"{cmd}-scenario-{cal}")
    case(cmd, f"--ic sine {short}", "--ic")
    case(cmd, f"--plant quantum {short}", "--plant")
    for ic, needle in (("missing", "--ic-file"), ("dir", "--ic-file"), ("random", "--ic-file"),
                       ("ic_trunc", "--ic-file"), ("empty", "--ic-file"), ("ic_noarr", "missing array(s) v"),
                       ("ic_nan", "array rho has non-finite values"), ("ic_jam", "jam density"),
                       ("ic_neg", "rho and v must be positive"), ("ic_beyond", "x must increase strictly within")):
        case(cmd, f"--ic-file {{{ic}}} {short}", needle, cid=f"{cmd}-ic-file-{ic}")
    case(cmd, f"--out {{afile}} {short}", "--out", cid=f"{cmd}-out-is-a-file")
    case(cmd, f"--out {{afile}}/sub {short}", "--out", cid=f"{cmd}-out-under-a-file")
    case(cmd, f"--out /proc/x {short}", "--out /proc/x", cid=f"{cmd}-out-proc")
    case(cmd, f"--T 20 --bogus 1 {'--controllers backstepping' if cmd == 'compare' else ''}".strip(), "--bogus",
         cid=f"{cmd}-unknown-option")

values("pde", "--controller", ("mpc", ""), extra="--T 20", needle="controller")
values("pde", "--kp", ("nan", "inf", "abc"), extra="--controller pi --T 20")
values("pde", "--ki", ("nan", "-inf", "abc"), extra="--controller pi --T 20")
# PI gains the plant cannot follow: the state leaves the admissible set, the line names the gains
for gains in ("--kp 1e6", "--ki 1e5", "--kp 1e6 --ki 1e5"):
    case("pde", f"--controller pi {gains} --T 20", "the PI gains drive the state out of the admissible set",
         cid=f"pde-pi-gains-{gains.replace(' ', '_')}")
case("pde", "--controller pi --kp 1e6 --T 20", "--kp 1e+06 --ki", cid="pde-pi-gains-named")
values("pde", "--sensing-window", ("0", "-1", *NONFINITE, "abc"), extra="--T 20")
values("pde", "--operator-tol", ("0", "-1", "nan"), extra="--controller no-kernels --T 20")
values("pde", "--operator-fallback", ("maybe",), extra="--controller no-kernels --T 20")
for w, needle in (("missing", "--weights"), ("dir", "--weights"), ("w_random", "w_random.pt"),
                  ("w_trunc", "w_trunc.pt"), ("w_json", "w_json.pt")):
    case("pde", f"--controller no-kernels --weights {{{w}}} --T 20", needle, cid=f"pde-weights-{w}")
for ctrl, other in (("no-kernels", "no_control_paper"), ("no-kernels", "pinn_kernels"), ("pinn-kernels", "no_kernels"),
                    ("no-control-paper", "no_kernels"), ("no-control-feedback", "pino_kernels")):
    case("pde", f"--controller {ctrl} --weights {WEIGHTS / other}.pt --T 20", f"not weights for {ctrl}",
         cid=f"pde-weights-{other}-as-{ctrl}")
case("pde", "--controller backstepping --weights {w_random} --T 20", "--weights", cid="pde-weights-for-backstepping")
values("compare", "--controllers", ("mpc", "backstepping,mpc", ","), extra="--T 20", needle="controller")
case("compare", "--controllers backstepping,pi,backstepping --T 20", "--controllers backstepping,pi,backstepping: lists a controller twice")
# a warning that would be printed before the run (q* outside the actuator limits) does not join the refusal
case("pde", "--q-max 4000 --controller mpc --T 20", "unknown controller 'mpc'", cid="pde-warning-and-unknown-controller")
case("pde", "--q-max 4000 --sensing-window -1 --T 20", "--sensing-window -1", cid="pde-warning-and-bad-window")
case("compare", "--q-max 4000 --controllers mpc --T 20", "unknown controller 'mpc' (--controllers)",
     cid="compare-warning-and-unknown-controller")

values("kernels", "--n", ("0", "-1", "1", "100000", "abc"))
case("kernels", "--scenario nowhere", "nowhere")
for cal, needle in (("cal_tau0", "equilibrium.tau = 0"), ("cal_fv99", "format_version 99"),
                    ("randomjson", "randomjson.json"), ("missing", "missing.json")):
    case("kernels", f"--scenario {{{cal}}}", needle, cid=f"kernels-scenario-{cal}")
case("kernels", "--method guess", "--method")
case("kernels", "--out {afile}", "--out", cid="kernels-out-is-a-file")
case("kernels", "--out /proc/x", "--out /proc/x", cid="kernels-out-proc")

# --- bench, list, main
case("bench", "--out {afile}", "--out", cid="bench-out-is-a-file")
case("bench", "--out /proc/x", "--out /proc/x", cid="bench-out-proc")
case("bench", "--repeat 3", "--repeat")
case("list", "--bogus", "--bogus")
case("list", "extra", "extra")
case("", "", "command", cid="no-command")
case("warp", "", "warp", cid="unknown-command")
values("main", "--seeds", ("1", "0", "-1", "abc", "100000"))
values("main", "--duration", ("0", "-5", *NONFINITE, "abc", "1e9"))
values("main", "--workers", ("0", "-1", "abc"))
case("main", "--duration 45", "--duration 45 s: not a whole number of control periods --dt 30 s")
case("main", "--out {afile}", "--out", cid="main-out-is-a-file")
case("main", "--out /proc/x", "--out /proc/x", cid="main-out-proc")

# --- calibrate
AGG = "--format aggregated --density-unit veh/km --flow-unit veh/h"
AGG3 = AGG + " --speed-unit km/h"
for f, extra, needle in (
        ("missing", "", "no such file"), ("dir", "", "is a directory"), ("random", "", "binary content"),
        ("random", AGG, "binary content"), ("empty", "", "empty.csv"), ("empty", AGG, "empty.csv"),
        ("trajtrunc", "", "truncated or corrupt"), ("aggtrunc", AGG3, "truncated or corrupt"),
        ("gzbin", "", "binary content"), ("trajbad", "", "column 'Local_Y', line 3: non-numeric value 'oops'"),
        ("trajcols", "", "trajcols.csv"), ("aggcols", AGG, "aggcols.csv"),
        ("aggnonnum", AGG, "non-numeric value 'lots'"), ("aggneg", AGG, "negative density"),
        ("aggheader", AGG, "header"), ("aggabove", AGG + " --rho-m 800", "--drop-above-jam"),
        ("aggallabove", AGG + " --rho-m 800 --drop-above-jam", "aggallabove.csv"),
        ("aggfree", AGG + " --rho-m 800", "congested branch"),
        ("agg", "--format aggregated --flow-unit veh/h", "the unit of density is not declared"),
        ("agg", AGG3.replace("veh/h", "veh/s"), "a factor of 3600"),
        ("agg", AGG3.replace("km/h", "m/s"), "a factor of 3.6"),
        ("agg", AGG3.replace("veh/km", "veh/mi"), "a factor of 1.609"),
        ("agg", AGG3.replace("veh/km", "veh/km/lane") + " --n-lanes 3", "a factor of 3"),
        ("agg", AGG.replace("veh/km", "furlongs"), "furlongs"),
        ("agg", AGG.replace("veh/h", "veh/fortnight"), "veh/fortnight"),
        ("agg", AGG3 + " --density-col occupancy", "occupancy"),
        ("agg", AGG + " --lanes 1-3", "--lanes"), ("agg", AGG + " --dx 50", "--dx"),
        ("agg", AGG + " --dt 30", "--dt"), ("agg", AGG + " --max-gap 2", "--max-gap"),
        ("agg", AGG + " --lenient", "--lenient"), ("agg", AGG + " --location us-101", "--location"),
        ("agg", AGG3 + " --x0 0 --x1 100", "no x column"),
        ("agg", "--format xml", "--format")):
    case("calibrate", f"{{{f}}} {extra}", needle, cid=f"calibrate-{f}-{'_'.join(extra.split()) or 'default'}")
for opt, vals in (("--rho-m", ("0", "-5", "nan", "inf")), ("--n-lanes", ("0", "-1", "abc")),
                  ("--vehicle-length", ("0", "-5", "nan")), ("--safety-factor", ("0", "-1", "nan")),
                  ("--ci-level", ("0", "1", "1.5", "nan")), ("--bootstrap", ("-1", "abc")), ("--seed", ("-1",)),
                  ("--rho-star", ("0", "-5", "nan", "inf")), ("--q-star", ("-1", "nan", "inf")),
                  ("--tau", ("0", "-1", "nan", "inf")), ("--length", ("0", "-1", "inf")),
                  ("--min-tts", ("-1", "nan")), ("--reference", ("paperish", "1,2", "1339,-2,0.3", "1339,16,1.5")),
                  ("--loss", ("l7",))):
    values("calibrate", opt, vals, extra="{agg} " + AGG3)
# an equilibrium the fitted diagram refuses, and a jam density nothing determines: the line names the option
case("calibrate", "{agg} " + AGG3 + " --rho-m 800 --rho-star 1", "--rho-star 1 veh/km: rho* = 1 veh/km is free flow",
     cid="calibrate-rho-star-in-free-flow")
case("calibrate", "{agg} " + AGG3 + " --rho-m 800 --q-star 99999", "--q-star 99999 veh/h: demand q*",
     cid="calibrate-q-star-above-capacity")
case("calibrate", "{agg} " + AGG3, "--rho-m", cid="calibrate-rho-m-undetermined")
# trajectory options: checked before the file is read (this file would be refused for its content)
for opt, vals in (("--dx", ("0", "-20", "nan")), ("--dt", ("0", "-15", "inf")), ("--frame-dt", ("0", "-0.1", "nan")),
                  ("--max-gap", ("0", "-1", "nan")), ("--lanes", ("abc", "3-1", "1,,x")), ("--x0", ("nan",)),
                  ("--t1", ("inf",))):
    values("calibrate", opt, vals, extra="{trajbad}")
case("calibrate", "{trajbad} --x0 400 --x1 380", "--x0 400 m must be below --x1 380 m")
case("calibrate", "{trajbad} --t0 90 --t1 90", "--t0 90 s must be below --t1 90 s")
case("calibrate", "{agg} " + AGG3 + " --rho-star 320 --q-star 2000", "--rho-star and --q-star")
case("calibrate", "{agg} " + AGG3 + " --rho-star 900 --rho-m 800", "--rho-star 900 veh/km must be below")
case("calibrate", "{agg} " + AGG + " --x-unit parsec", "--x-unit")
case("calibrate", "{agg} " + AGG + " --out {afile}", "--out", cid="calibrate-out-is-a-file")
case("calibrate", "{agg} " + AGG + " --out /proc/x", "--out /proc/x", cid="calibrate-out-proc")
case("calibrate", "{agg} " + AGG3 + " --out {out}", "rho_m", cid="calibrate-no-rho_m-nothing-written")

# --- train (refused before any dataset or training work)
case("train", "everything", "target")
values("train", "--data-fraction", ("0", "-0.5", "1.5", "nan"), extra="no-kernels")
values("train", "--threads", ("0", "-1"), extra="no-kernels")
values("train", "--workers", ("0", "-2"), extra="dataset")
values("train", "--seed", ("-1", "abc"), extra="no-kernels")
values("train", "--data-margin", ("0", "3", "nan"), extra="dataset")
values("train", "--adam-steps", ("-1",), extra="no-kernels --method adam")
values("train", "--lbfgs-steps", ("-1",), extra="no-kernels --method adam")
values("train", "--lbfgs-rounds", ("0",), extra="no-kernels --method adam")
values("train", "--finetune-steps", ("-1",), extra="no-kernels")
values("train", "--physics-weight", ("-1", "nan"), extra="pino-kernels")
values("train", "--n-runs", ("0", "-1"), extra="no-control-feedback")
values("train", "--fractions", ("0", "1.5", "nan"), extra="ablation")
case("train", "no-kernels --out {dir}", "--out", cid="train-out-is-a-directory")
case("train", "dataset --data-dir {afile}", "--data-dir", cid="train-data-dir-is-a-file")
case("train", "evaluate --report-dir {afile}", "--report-dir", cid="train-report-dir-is-a-file")
case("train", "evaluate --report-dir /proc/x", "--report-dir /proc/x", cid="train-report-dir-proc")
case("train", "no-kernels --out /proc/x/w.pt", "--out /proc/x/w.pt", cid="train-out-proc")
case("train", "no-kernels --out {afile}/w.pt", "--out", cid="train-out-under-a-file")

# --- SUMO commands (refused before SUMO starts)
for cmd in ("sumo", "sumo-compare"):
    values(cmd, "--duration", ("0", "-5", *NONFINITE, "abc", "1e9"))
    values(cmd, "--dt", ("0", "-1", "7.3", "inf", "nan"), needle="must be a positive multiple of the SUMO step 0.5 s")
    case(cmd, "--dt=-inf", "--dt -inf: must be a positive multiple of the SUMO step 0.5 s")
    case(cmd, "--dt -inf", "argument --dt: expected one argument")  # argparse reads -inf as an option
    values(cmd, "--window", ("0", "-1", "nan", "1e6"))
    values(cmd, "--queue-max", ("0", "-1", "abc"))
    case(cmd, "--duration 10 --dt 30", "--duration 10 s: shorter than the control period --dt 30 s")
    case(cmd, "--duration 45 --dt 30", "--duration 45 s: not a whole number of control periods --dt 30 s")
    case(cmd, "--scenario atlantis", "atlantis")
    for f, needle in (("missing", "missing.json"), ("randomjson", "randomjson.json"), ("sumo_noconfig", "sumo_noconfig.json"),
                      ("sumo_badcfg", "sumo_badcfg.json"), ("sumo_unknown", "sumo_unknown.json"),
                      ("sumo_str", "key warmup = 'long' must be a number"), ("sumo_list", "sumo_list.json"), ("dir", "a_dir.json")):
        case(cmd, f"--scenario {{{f}}}", needle, cid=f"{cmd}-scenario-{f}")
    for f, needle in (("missing", "--calibration"), ("dir", "--calibration"), ("cal_tau0", "equilibrium.tau = 0"),
                      ("cal_fv99", "format_version 99"), ("randomjson", "randomjson.json")):
        case(cmd, f"--calibration {{{f}}}", needle, cid=f"{cmd}-calibration-{f}")
    case(cmd, "--vehicles some", "--vehicles")
    case(cmd, "--sensing loops", "--sensing")
    case(cmd, "--sensing detectors --vehicles all", "--sensing detectors reads no vehicle per step: it needs --vehicles sensed")
    case(cmd, "--out {afile}", "--out", cid=f"{cmd}-out-is-a-file")
    case(cmd, "--out /proc/x", "--out /proc/x", cid=f"{cmd}-out-proc")
values("sumo", "--seed", ("-1", "abc", "4294967296"))
values("sumo", "--amber", ("-1", "11", "nan"))
values("sumo", "--r-max", ("0", "-5", "nan", "5000"))
case("sumo", "--r-max 2000 --amber 5", "--r-max 2000 veh/h: with --amber 5 s")
values("sumo", "--cars-per-green", ("3",))
values("sumo", "--ramp-lanes", ("0",))
values("sumo", "--controller", ("mpc",), needle="controller")
case("sumo", "--controller vsl-backstepping --out {out}", "vsl-backstepping commands the inlet")
case("sumo", "--controller cascade-backstepping --out {out}", "cascade-backstepping commands gantries")
case("sumo", "--scenario sumo-ngsim-i80-gantries --sensing detectors --out {out}", "senses by the trajectories")
case("sumo-frontier", "--grid {grid_ok} --controller two-sided-backstepping --out {out}", "no VSL zone")
case("sumo-frontier", "--grid {grid_ok} --controller open-loop --out {out}", "must differ from the baseline")
values("sumo", "--backend", ("carrier-pigeon",))
for s in ("abc", "-1", "5-1", "1,1", "", "1-", ",", "1.5", "1-99999999999", "4294967296"):
    case("sumo-compare", f"--seeds={shlex.quote(s)}", "--seeds", cid=f"sumo-compare---seeds={s}")
values("sumo-compare", "--workers", ("0", "-1"))
for cmd, extra in (("sumo-compare", ""), ("sumo-frontier", " --grid {grid_ok}")):
    case(cmd, "--seed-set foo" + extra, "--seed-set", cid=f"{cmd}-seed-set-unknown")
    case(cmd, "--seed-set development --seeds 1-5 --out {out}" + extra, "--seed-set development and --seeds 1-5",
         cid=f"{cmd}-seed-set-with-seeds")
values("sumo-compare", "--bootstrap", ("50", "-5"))
values("sumo-compare", "--controllers", ("mpc", "backstepping,backstepping", ",", "two-sided-backstepping"),
       needle="--controllers")
case("sumo-compare", f"--scheduler {UNREACHABLE} --out {{out}}", "--scheduler", cid="sumo-compare-scheduler-unreachable")
case("sumo-frontier", f"--grid {{grid_ok}} --scheduler {UNREACHABLE} --out {{out}}", "--scheduler", cid="sumo-frontier-scheduler-unreachable")

for f, needle in (("missing", "--grid"), ("dir", "--grid"), ("random", "--grid"), ("grid_syntax", "not valid TOML"),
                  ("grid_knob", "grid.warp_factor"), ("grid_str", "grid.r_max_veh_h"), ("grid_range", "grid.r_max_veh_h = 1000000000.0 is outside [180, 1800]"),
                  ("grid_none", "'grid' table"), ("grid_dup", "grid.dt_s lists a value twice"), ("grid_bad", "not valid JSON"),
                  ("study_empty", "'grid' table")):
    case("sumo-frontier", f"--grid {{{f}}}", needle, cid=f"sumo-frontier-grid-{f}")
case("sumo-frontier", "", "--grid", cid="sumo-frontier-no-grid")
GRID = "--grid {grid_ok}"
for opt, vals in (("--seeds", ("1", "abc", "-1", "5-1")), ("--duration", ("0", "-5", "nan", "inf")),
                  ("--workers", ("0", "-1")), ("--controller", ("mpc",))):
    values("sumo-frontier", opt, vals, extra=GRID, needle="controller" if opt == "--controller" else opt)
case("sumo-frontier", GRID + " --calibration {missing}", "--calibration", cid="sumo-frontier-calibration-missing")
case("sumo-frontier", GRID + " --out {afile}", "--out", cid="sumo-frontier-out-is-a-file")

values("sumo-calibrate", "--duration", ("-5", "0", *NONFINITE, "abc"), extra="--out {out}")
values("sumo-calibrate", "--seed", ("-1", "abc", "4294967296"), extra="--out {out}")
case("sumo-calibrate", "--scenario atlantis --out {out}", "atlantis")
case("sumo-calibrate", "--scenario {randomjson} --out {out}", "randomjson.json", cid="sumo-calibrate-scenario-random")
case("sumo-calibrate", "--out {afile}", "--out", cid="sumo-calibrate-out-is-a-file")
case("sumo-calibrate", "--out /proc/x", "--out /proc/x", cid="sumo-calibrate-out-proc")

for s in ("abc", "-1", "5-1", "1,1"):
    case("sumo-identify", f"--seeds={shlex.quote(s)} --out {{out}}", "--seeds", cid=f"sumo-identify---seeds={s}")
values("sumo-identify", "--dq", ("0", "0.5", "-0.5", "nan", "abc"), extra="--out {out}")
case("sumo-identify", "--scenario atlantis --out {out}", "atlantis")
case("sumo-identify", "--out {afile}", "--out", cid="sumo-identify-out-is-a-file")

values("sumo-realism", "--seed", ("-1", "abc", "4294967296"), extra="--out {out}")
values("sumo-realism", "--workers", ("0", "65", "abc"), extra="--out {out}")
values("sumo-realism", "--duration", ("100", "7300", "210", "nan", "inf", "abc"), extra="--out {out}")
case("sumo-realism", "--scenario atlantis --out {out}", "atlantis")
case("sumo-realism", "--scenario {sumo_badcfg} --out {out}", "sumo_badcfg.json", cid="sumo-realism-scenario-badcfg")
case("sumo-realism", "--out /proc/x", "--out /proc/x", cid="sumo-realism-out-proc")

# --- sumo-drivers (car-following calibration on trajectory data)
for f, needle in (("missing", "no such file"), ("dir", "is a directory"), ("random", "binary content"),
                  ("empty", "empty.csv"), ("trajtrunc", "truncated or corrupt"), ("gzbin", "binary content"),
                  ("trajbad", "trajbad.csv, column 'Lane_ID'"), ("trajcols", "trajcols.csv")):
    case("sumo-drivers", f"{{{f}}} --out {{out}}", needle, cid=f"sumo-drivers-{f}")
values("sumo-drivers", "--min-duration", ("0", "2", "301", *NONFINITE, "abc"), extra="--out {out}")
values("sumo-drivers", "--step", ("0", "0.25", "1.5", "-0.5", *NONFINITE, "abc"), extra="--out {out}")
values("sumo-drivers", "--seed", ("-1", "abc", "4294967296"), extra="--out {out}")
values("sumo-drivers", "--lanes", ("7-3", "abc"), extra="--out {out}")
values("sumo-drivers", "--objective", ("rmse", ""), extra="--out {out}")
case("sumo-drivers", "--out /proc/x", "--out /proc/x", cid="sumo-drivers-out-proc")
values("sumo-drivers", "--types", ("1", "1001", "abc"), extra="--out {out}")
values("sumo-drivers", "--draw-seed", ("-1", "abc"), extra="--out {out}")
case("sumo-drivers", "--scenario-out {afile} --out {out}", "--scenario-out", cid="sumo-drivers-scenario-out-not-json")
case("sumo-drivers", "--scenario-out /no/such/dir/x.json --out {out}", "--scenario-out", cid="sumo-drivers-scenario-out-no-dir")
case("sumo-drivers", "--scenario-out {out}.json --base atlantis --out {out}", "--base atlantis",
     cid="sumo-drivers-base-unknown")
case("sumo-drivers", "--model w99 --scenario-model idm --scenario-out {out}.json --out {out}", "--scenario-model",
     cid="sumo-drivers-scenario-model-not-fitted")

# --- study
for f, needle in (("missing", "missing.json"), ("dir", "a_dir.json"), ("random", "random.bin"),
                  ("study_syntax", "study_syntax.toml"), ("study_scen", "unknown scenario 'atlantis'"),
                  ("study_ctrl", "unknown controller 'mpc'"), ("study_seed", "seed"),
                  ("study_cal", "equilibrium.tau = 0"), ("study_calfv", "format_version 99"),
                  ("study_plant", "unknown plant 'quantum'"), ("study_key", "speed_of_light"),
                  ("study_box", "box:0"), ("study_empty", "study_empty.toml"), ("study_nx", "study.nx"),
                  ("study_horizon", "study.horizon"), ("study_axis", "q_max_veh_h"), ("study_table", "extra"),
                  ("study_nosweep", "sweep"), ("cal_ok", "cal_ok.json")):
    case("study", f"{{{f}}} --out {{out}}", needle, cid=f"study-file-{f}")
case("study", "atlantis --out {out}", "atlantis", cid="study-unknown-name")
values("study", "--workers", ("-1", "abc"), extra="paper --out {out}")
values("study", "--max-runs", ("0", "-1", "abc"), extra="paper --out {out}")
case("study", f"paper --scheduler {UNREACHABLE} --out {{out}}", "--scheduler", cid="study-scheduler-unreachable")
case("study", "paper --out {afile}", "--out", cid="study-out-is-a-file")
case("study", "paper --out /proc/x", "--out /proc/x", cid="study-out-proc")


# --- strict inputs: scenario files, calibration files, study and grid files
for name, needle in SUMO_STRICT_NEEDLES.items():
    case("sumo", f"--scenario {{{name}}} --out {{out}}", needle, cid=f"sumo-strict-{name}")
for name in ("sumo_cfm", "sumo_sf", "sumo_cfkey", "sumo_speed", "sumo_boolspeed"):
    for cmd in ("sumo-compare", "sumo-calibrate", "sumo-identify", "sumo-realism"):
        case(cmd, f"--scenario {{{name}}} --out {{out}}", SUMO_STRICT_NEEDLES[name], cid=f"{cmd}-strict-{name}")
    case("sumo-frontier", f"--grid {{grid_ok}} --scenario {{{name}}} --out {{out}}", SUMO_STRICT_NEEDLES[name],
         cid=f"sumo-frontier-strict-{name}")
for name, needle in CAL_STRICT_NEEDLES.items():
    case("pde", f"--scenario {{{name}}} --T 20", needle, cid=f"pde-strict-{name}")
    case("sumo", f"--calibration {{{name}}} --out {{out}}", needle, cid=f"sumo-strict-{name}")
for name in ("cal_Tau", "cal_fdbool"):
    case("kernels", f"--scenario {{{name}}}", CAL_STRICT_NEEDLES[name], cid=f"kernels-strict-{name}")
    case("compare", f"--scenario {{{name}}} --T 20 --controllers backstepping", CAL_STRICT_NEEDLES[name],
         cid=f"compare-strict-{name}")
for name in STUDY_STRICT:
    case("study", f"{{{name}}} --out {{out}}", "study.horizon", cid=f"study-strict-{name}")
for name, needle in (("grid_bool", "grid.r_max_veh_h"), ("grid_inf", "grid.r_max_veh_h"), ("grid_nan", "grid.dt_s"),
                     ("grid_empty", "grid.r_max_veh_h")):
    case("sumo-frontier", f"--grid {{{name}}} --out {{out}}", needle, cid=f"sumo-frontier-strict-{name}")
for cmd, extra in (("study", "paper"), ("sumo-compare", ""), ("sumo-frontier", "--grid {grid_ok}")):
    case(cmd, f"{extra} --scheduler not-an-address --out {{out}}".strip(), "--scheduler", cid=f"{cmd}-scheduler-malformed")


# ------------------------------------------------------------------------------ running a case
class CaseTookTooLong(Exception):
    pass


def _expand(argv: str, files: dict, out: Path) -> list[str]:
    return [t.format(**files, out=out) for t in shlex.split(argv)]


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    def alarm(signum, frame):
        raise CaseTookTooLong(f"not refused within {CASE_LIMIT_S} s: real work started")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(CASE_LIMIT_S)
    try:
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse's refusals
            rc = e.code
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_there_are_at_least_200_cases_covering_every_command():
    from cosim.cli import build_parser

    import argparse

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    covered = {c[1].split()[0] for c in CASES if c[1]}
    assert set(sub.choices) <= covered, set(sub.choices) - covered
    assert len(CASES) >= 200
    assert len({c[0] for c in CASES}) == len(CASES)  # readable, unique ids


@pytest.mark.parametrize("argv, needle", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_refused_in_one_line(argv, needle, files, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)  # default output folders (out/...) would land here, and are checked
    import cosim.cli.train as cli_train  # its defaults are absolute paths in the repository: moved here too
    import cosim.operators.training as training

    monkeypatch.setattr(cli_train, "DATA_DIR", tmp_path / "out" / "datasets")
    monkeypatch.setattr(training, "DATA_DIR", tmp_path / "out" / "datasets")
    monkeypatch.setattr(training, "WEIGHTS_DIR", tmp_path / "out" / "weights")
    out = tmp_path / "out-dir"
    files = dict(files, grid_ok=_grid_ok(tmp_path))
    rc, stdout, stderr = _run(_expand(argv, files, out), capsys)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert rc == 2, (rc, stderr[-2000:])
    assert "Traceback" not in stderr
    assert "weights_only" not in stderr  # torch's advice to load untrusted files unsafely is never passed on
    assert len(lines) == 1, stderr
    assert needle in lines[0], lines[0]
    assert stdout == ""
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if not p.is_dir()) if out.exists() else []
    assert written == []  # at most empty folders: no file that a rerun could take for a result
    assert not (tmp_path / "out").exists()  # no default output folder either


def _grid_ok(d: Path) -> str:
    p = d / "grid.toml"
    p.write_text("[grid]\nr_max_veh_h = [540, 900]\n")
    return str(p)


# ------------------------------------------------------------------------------ the same in a subprocess
SUBPROCESS_CASES = [
    ("pde", "--dt inf", "--dt inf"),
    ("pde", "--nx abc", "--nx"),
    ("calibrate", "{random}", "binary content"),
    ("study", "{study_cal} --out {out}", "equilibrium.tau = 0"),
    ("sumo-calibrate", "--duration -5 --out {out}", "--duration -5"),
    ("pde", "--controller no-kernels --weights {w_random} --T 20", "w_random.pt"),
    ("sumo-compare", "--seeds abc --out {out}", "--seeds"),
    ("train", "no-kernels --threads 0", "--threads"),
    ("sumo", "--scenario {sumo_cfm} --out {out}", "carFollowModel 'Bogus'"),
    ("sumo", "--scenario {sumo_speed} --out {out}", "maxSpeed = 1000.0"),
    ("sumo-compare", "--scenario {sumo_cfkey} --out {out}", "cf_params 'cc99'"),
    ("pde", "--scenario {cal_Tau} --T 20", "'Tau'"),
    ("study", "{study_hinf} --out {out}", "study.horizon"),
    ("study", "paper --scheduler not-an-address --out {out}", "--scheduler"),
]


@pytest.mark.parametrize("cmd, args, needle", SUBPROCESS_CASES, ids=[f"{c}-{a.split()[0]}" for c, a, _ in SUBPROCESS_CASES])
def test_no_traceback_reaches_the_terminal(cmd, args, needle, files, tmp_path):
    out = tmp_path / "out-dir"
    argv = [sys.executable, "-m", "cosim.cli", cmd, *_expand(args, files, out)]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.run(argv, capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(lines) == 1, p.stderr[-2000:]
    assert needle in lines[0] and p.stdout == ""
    assert not out.exists()


def test_drop_above_jam_counts_the_cells_it_drops(files, capsys):
    """The option named by the refusal above: the same file fits once the two jammed cells are dropped."""
    rc, stdout, stderr = _run(["calibrate", files["aggabove"], *AGG.split(), "--rho-m", "800", "--drop-above-jam",
                               "--json"], capsys)
    assert rc == 0, stderr
    d = json.loads(stdout)
    assert d["data"]["n_cells_above_jam_dropped"] == 2 and d["data"]["n_cells"] == 200
    assert any("2 of 202 cells at or above the jam density" in n for n in d["data"]["notes"])


def test_missing_shipped_weights_are_named(monkeypatch, capsys, tmp_path):
    """A controller whose shipped weights file is gone: the line names the file, not 'unknown controller'."""
    import cosim.controllers as C

    monkeypatch.setattr(C, "WEIGHTS_DIR", tmp_path)
    for argv in (["pde", "--controller", "no-kernels", "--T", "20"], ["sumo", "--controller", "no-kernels"],
                 ["sumo-compare", "--controllers", "open-loop,no-kernels", "--out", str(tmp_path / "o")]):
        rc, stdout, stderr = _run(argv, capsys)
        assert rc == 2 and "unknown controller" not in stderr, stderr
        assert f"no-kernels: its weights file {tmp_path / 'no_kernels.pt'} is missing" in stderr
        assert "cosim train no-kernels" in stderr and len(stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_metering_panel_has_a_legend_entry_for_every_line():
    """The SUMO metering-rate panel (rate on the left axis, ramp queue on the right): one legend, every line in it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cosim.plots.sumo import metering_panel

    fig, ax = plt.subplots()
    t = np.arange(10.0) * 30
    a2 = metering_panel(ax, t, np.full(10, 0.2), np.arange(10))
    lines = ax.get_lines() + a2.get_lines()
    legend = ax.get_legend()
    assert len(lines) == 2 and legend is not None
    assert [tx.get_text() for tx in legend.get_texts()] == [ln.get_label() for ln in lines]
    plt.close(fig)


# ------------------------------------------------------------------------------ what SUMO itself refuses
SUMO_REFUSES = [("emission", {"demand": {"mix": {"car": {"emissionClass": "HBEFA9/none"}}}}, "emissionClass"),
                ("args", {"sumo_args": ["--no-such-option", "1"]}, "no-such-option")]


@pytest.mark.parametrize("cmd", ["sumo", "sumo-compare"])
@pytest.mark.parametrize("name, config, needle", SUMO_REFUSES, ids=[c[0] for c in SUMO_REFUSES])
def test_sumo_refusing_a_scenario_is_one_line(cmd, name, config, needle, tmp_path):
    """A scenario that passes the checks here but that SUMO refuses when it starts: one line naming
    the scenario file and SUMO's reason, exit 2, no traceback, nothing left under --out."""
    from sumo_marks import netconvert_available

    if not netconvert_available():
        pytest.skip("SUMO binaries (eclipse-sumo wheel) not installed")
    scen = tmp_path / f"{name}.json"
    scen.write_text(json.dumps({"name": name, "config": config}))
    shutil.copy(ROOT / "cosim" / "sumo" / "presets" / "sumo-ngsim-i80_calibration.json", tmp_path / f"{name}_calibration.json")
    out = tmp_path / "out-dir"
    extra = ["--controllers", "open-loop", "--seeds", "1-2", "--workers", "1"] if cmd == "sumo-compare" else []
    argv = [sys.executable, "-m", "cosim.cli", cmd, "--scenario", str(scen), "--duration", "30", *extra, "--out", str(out)]
    p = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                       cwd=tmp_path, stdin=subprocess.DEVNULL)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("sumo runs")]
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(lines) == 1, p.stderr[-2000:]
    assert f"--scenario {scen}: SUMO refused it" in lines[0] and needle in lines[0]
    assert not out.exists() or not [q for q in out.rglob("*") if q.is_file()]
