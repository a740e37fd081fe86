"""`cosim calibrate` end to end: the shipped real I-80 file, an exact synthetic SUMO export,
an aggregated table, errors; and the result file as a scenario for the core."""

import json
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from calibration.calibrate import load_calibration
from calibration.readers import read_trajectories, write_ngsim
from cosim.cli.calibrate import build_parser
from models.fd import ThreeParameter

ROOT = Path(__file__).resolve().parents[1]
I80 = ROOT / "data" / "ngsim_i80_0400-0415_camera6_coifman_li.csv.gz"  # shipped (data/README.md)
needs_i80 = pytest.mark.skipif(not I80.exists(), reason=f"shipped NGSIM I-80 file missing at {I80}")


def _run(argv, capsys):
    args = build_parser().parse_args(["calibrate", *map(str, argv)])
    rc = args.func(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


@needs_i80
def test_real_i80_file_reads_fast_and_matches_its_description():
    t0 = time.perf_counter()
    tr = read_trajectories(I80)
    assert time.perf_counter() - t0 < 10.0  # seconds, not minutes
    assert tr.report["rows_read"] == 215_244 and tr.n_vehicles == 2_283
    assert int(np.sum(tr.lane == 9)) == 445
    ext = tr.extent()
    assert ext["x"][0] == pytest.approx(378.7, abs=0.2)
    assert ext["x"][1] == pytest.approx(462.8, abs=0.2)
    assert ext["t"] == pytest.approx([0.1, 1003.1])


@needs_i80
def test_real_i80_calibrates_end_to_end(tmp_path, capsys):
    out_dir = tmp_path / "cal"
    rc, out, err = _run([I80, "--lanes", "1-6", "--x0", 380, "--x1", 440, "--t0", 0, "--t1", 990,
                         "--dx", 20, "--dt", 15, "--rho-star", 320, "--reference", "paper",
                         "--json", "--out", out_dir], capsys)
    assert rc == 0, err
    obj = json.loads(out)  # exactly one JSON object on stdout
    s = obj["summary"]
    for key in ("zeta_veh_h", "kappa", "p", "rho_m_veh_km", "rmse_veh_h", "r2", "n_cells",
                "v_star", "lambda1", "lambda2"):
        assert np.isfinite(s[key]), key
    assert s["n_cells"] == 3 * 66 and s["rho_m_veh_km"] == pytest.approx(800.0)
    # measured on this file (docs/calibration.md): a flow peak near the paper's, in the data
    assert 230 < s["rho_c_veh_km"] < 300
    assert 7000 < s["q_max_veh_h"] < 9500
    assert 25 < s["v_f_km_h"] < 45
    assert 0 < s["lambda2"] < 10 and 5 < s["lambda1"] < 9
    assert 0.1 < s["r2"] < 0.8  # noisy 20 m x 15 s cells on 60 m of road: low R^2
    # the fit beats the paper's curve on these cells (it is fitted to them)
    ref = obj["fit"]["reference"]
    assert ref["rmse_veh_h"] > s["rmse_veh_h"]
    # files: result and plots, the result loads and is a scenario for the core
    for name in ("calibration.json", "fd_fit.png", "fields.png"):
        assert (out_dir / name).stat().st_size > 1000, name
    fd, rho_star, d = load_calibration(out_dir / "calibration.json")
    assert isinstance(fd, ThreeParameter) and rho_star == pytest.approx(0.32)
    assert d["data"]["window"] == {"x0": 380.0, "x1": 440.0, "t0": 0.0, "t1": 990.0}
    assert np.array(d["data"]["cells"]["density"]).shape == (66, 3)
    assert d["equilibrium"]["lambda2"] == pytest.approx(s["lambda2"])
    scenarios = pytest.importorskip("cosim.scenarios")
    sc = scenarios.get_scenario(str(out_dir / "calibration.json"))
    assert sc.model.lambda2 == pytest.approx(s["lambda2"], rel=1e-9)


@needs_i80
def test_real_i80_default_window_is_the_region_every_lane_observes(capsys):
    rc, out, err = _run([I80, "--lanes", "1-6", "--json"], capsys)
    assert rc == 0, err
    obj = json.loads(out)
    w = obj["data"]["window"]
    assert obj["data"]["window_source"] == "observed region (default)"
    # lane 1 leaves the camera view near 446 m, the others near 452 m: 3 cells of 20 m
    assert w["x0"] == pytest.approx(381.0) and w["x1"] == pytest.approx(441.0)
    assert obj["equilibrium"] is None and "lambda2" not in obj["summary"]
    # one bound given: the others complete it in whole cells inside the observed region
    rc, out, err = _run([I80, "--lanes", "1-6", "--x0", 385, "--t1", 600, "--json"], capsys)
    assert rc == 0, err
    w = json.loads(out)["data"]["window"]
    assert w == {"x0": 385.0, "x1": 445.0, "t0": 15.0, "t1": 600.0}


@needs_i80
def test_real_i80_hov_lane_alone_is_refused_as_free_flow(capsys):
    # lane 1 (HOV) runs at about 60 km/h while lanes 2-6 queue: no congested branch in it
    rc, out, err = _run([I80, "--lanes", "1", "--x0", 380, "--x1", 440, "--t0", 0, "--t1", 990],
                        capsys)
    assert rc == 2 and out == ""
    assert "cannot identify the congested branch" in err and "all points are in free flow" in err


def _exact_sumo_export(path, fd_pooled, n_lanes=2, T=60.0, counts=(3, 6, 9, 12, 15, 18, 21)):
    """Uniform platoons, one stationary state per 60 s block, both branches, written with
    write_ngsim. Each lane's state has Q_lane T = n vehicles (an integer), which makes the Edie
    cells exact: every cell holds (k, Q(k)) of the diagram."""
    rho_c, rho_m = fd_pooled.rho_c, fd_pooled.rho_m
    states = []
    for n in counts:
        q = n_lanes * n / T
        if q >= float(fd_pooled.Q(rho_c)):
            continue
        for lo, hi in ((1e-9, rho_c), (rho_c, rho_m * (1 - 1e-9))):
            states.append(brentq(lambda k: float(fd_pooled.Q(k)) - q, lo, hi, xtol=1e-15))
    ids, ts, xs, vs, ls = [], [], [], [], []
    nid = 0
    for b, k in enumerate(states):
        kl, v = k / n_lanes, float(fd_pooled.V(k))
        s = 1.0 / kl
        tt = b * T + np.arange(0.0, T + 0.5, 1.0)  # 1 s SUMO steps, block [bT, (b+1)T]
        for lane in range(n_lanes):
            x_front = 100.0 + 2 * s
            j = np.arange(int((x_front + v * T + 2 * s) / s) + 1)
            x_start = x_front - j * s + lane * 0.37 * s
            for x_j in x_start:
                ids.append(np.full(tt.size, f"f{nid}"))
                ts.append(tt)
                xs.append(x_j + v * (tt - tt[0]))
                vs.append(np.full(tt.size, v))
                ls.append(np.full(tt.size, lane))
                nid += 1
    write_ngsim(path, np.concatenate(ids), np.concatenate(ts), np.concatenate(xs),
                np.concatenate(vs), np.concatenate(ls), frame_dt=1.0)
    return states


def test_sumo_export_calibrates_to_the_generating_diagram(tmp_path, capsys):
    truth = ThreeParameter.from_units(1339.38 / 3, 16.53, 0.28, 800.0 / 3)  # 2 lanes
    p = tmp_path / "segment_fcd.csv.gz"
    states = _exact_sumo_export(p, truth)
    T_end = 60.0 * len(states)
    rc, out, err = _run([p, "--format", "sumo", "--x0", 0, "--x1", 100, "--dx", 50, "--t0", 0,
                         "--t1", T_end, "--dt", 60, "--json", "--q-star", 2000,
                         "--out", tmp_path / "o", "--no-plots"], capsys)
    assert rc == 0, err
    obj = json.loads(out)
    prm = obj["fit"]["params"]
    assert prm["zeta"]["value"] == pytest.approx(truth.zeta, rel=1e-5)
    assert prm["kappa"]["value"] == pytest.approx(truth.kappa, rel=1e-5)
    assert prm["p"]["value"] == pytest.approx(truth.p, rel=1e-5)
    assert obj["fit"]["r2"] == pytest.approx(1.0, abs=1e-9)
    assert obj["data"]["n_lanes"] == 2 and obj["fd"]["rho_m"] == pytest.approx(2 / 7.5)
    assert obj["summary"]["n_cells"] == 2 * len(states)
    assert obj["equilibrium"]["q_star_veh_h"] == pytest.approx(2000.0, rel=1e-6)
    assert not (tmp_path / "o" / "fd_fit.png").exists()


def test_aggregated_table_via_cli(tmp_path, capsys):
    truth = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
    rng = np.random.default_rng(31)
    xs, ts = np.arange(10) * 50.0, np.arange(30) * 60.0
    X, Tt = np.meshgrid(xs, ts)
    k = rng.uniform(0.05, 0.8, X.size) * 0.8
    q = truth.Q(k) * (1 + rng.normal(0, 0.03, k.size))
    lines = ["x_m,t_s,k_per_lane,q_per_lane"] + [
        f"{a},{b},{kk * 1e3 / 6:.5f},{qq * 3600 / 6:.4f}"
        for a, b, kk, qq in zip(X.ravel(), Tt.ravel(), k, q)]
    p = tmp_path / "detectors.csv"
    p.write_text("\n".join(lines) + "\n")
    base = [p, "--format", "aggregated", "--density-col", "k_per_lane", "--flow-col",
            "q_per_lane", "--x-col", "x_m", "--t-col", "t_s", "--n-lanes", 6]
    rc, out, err = _run(base + ["--density-unit", "veh/km/lane", "--flow-unit", "veh/h/lane",
                                "--rho-star", 320, "--json", "--out", tmp_path / "o"], capsys)
    assert rc == 0, err
    obj = json.loads(out)
    for name, val in (("zeta", truth.zeta), ("kappa", truth.kappa), ("p", truth.p)):
        lo, hi = obj["fit"]["params"][name]["ci"]
        assert lo < val < hi, name
    assert (tmp_path / "o" / "fields.png").exists()  # x, t columns form a grid
    # the units are never guessed
    rc, out, err = _run(base + ["--flow-unit", "veh/h/lane"], capsys)
    assert rc == 2 and "the unit of density is not declared" in err and out == ""


def test_cli_errors_are_clear_and_exit_2(tmp_path, capsys):
    p = tmp_path / "bad.csv"
    p.write_text("Vehicle_ID,Frame_ID,Local_Y,v_Vel\n1,1,100,30\n1,2,oops,30\n")
    rc, out, err = _run([p], capsys)
    assert rc == 2 and out == ""
    assert "bad.csv, column 'Local_Y', line 3: non-numeric value 'oops'" in err
    rc, out, err = _run([tmp_path / "missing.csv"], capsys)
    assert rc == 2 and "no such file" in err
    free = tmp_path / "free.csv"  # a fast platoon only: free flow, no congested branch
    rows = ["Vehicle_ID,Frame_ID,Local_Y,v_Vel,Lane_ID"]
    for i in range(200):
        for f in range(1, 301, 10):
            rows.append(f"{i},{f + 20 * i},{(f / 10) * 80 + 0.0},80,1")
    free.write_text("\n".join(rows) + "\n")
    rc, out, err = _run([free, "--x0", 0, "--x1", 1000, "--dx", 100, "--dt", 10,
                         "--t0", 0, "--t1", 400, "--n-lanes", 1], capsys)
    assert rc == 2
    assert "cannot identify the congested branch" in err and "all points are in free flow" in err


def test_calibration_layer_imports_without_matplotlib_or_cosim():
    import subprocess
    import sys

    code = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'matplotlib', 'torch', 'libsumo', 'traci', 'cosim'}:
            raise ImportError('blocked ' + name)
sys.meta_path.insert(0, Block())
import calibration.readers, calibration.edie, calibration.fit, calibration.calibrate
print('ok')
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"


def test_unreadable_inputs_refused_in_one_line(tmp_path, capsys):
    import gzip as _gz

    src = Path("data/ngsim_i80_0400-0415_camera6_coifman_li.csv.gz")
    trunc = tmp_path / "trunc.csv.gz"
    trunc.write_bytes(src.read_bytes()[:30000])
    rand = tmp_path / "rand.bin"
    rand.write_bytes(np.random.default_rng(0).bytes(4000))
    gzbin = tmp_path / "bin.csv.gz"
    gzbin.write_bytes(_gz.compress(np.random.default_rng(1).bytes(4000)))
    folder = tmp_path / "folder"
    folder.mkdir()
    rows = "density,flow\n" + "".join(f"{20 + i % 90},{1000 + i % 700}\n" for i in range(40000))
    aggtrunc = tmp_path / "agg.csv.gz"
    aggtrunc.write_bytes(_gz.compress(rows.encode())[:20000])
    agg = ["--format", "aggregated", "--density-unit", "veh/km", "--flow-unit", "veh/h"]
    for path, extra, msg in ((trunc, [], "the compressed file is truncated or corrupt"),
                             (aggtrunc, agg, "the compressed file is truncated or corrupt"),
                             (rand, [], "binary content, not a text table"), (rand, agg, "binary content"),
                             (gzbin, [], "binary content, not a text table"), (gzbin, agg, "binary content"),
                             (folder, [], "is a directory, not a data file"), (folder, agg, "is a directory")):
        rc, out, err = _run([path, *extra], capsys)
        assert rc == 2 and msg in err and "Traceback" not in err and out == "", (path, extra, err)
        assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("opt", [["--lanes", "1-3"], ["--dx", "50"], ["--dt", "30"], ["--max-gap", "2"], ["--lenient"]])
def test_trajectory_options_refused_on_aggregated_tables(tmp_path, capsys, opt):
    p = tmp_path / "agg.csv"
    p.write_text("density,flow\n" + "".join(f"{20 + i},{900 + 10 * i}\n" for i in range(50)))
    rc, out, err = _run([p, "--format", "aggregated", "--density-unit", "veh/km", "--flow-unit", "veh/h", *opt], capsys)
    assert rc == 2 and f"{opt[0]}" in err and "applies to trajectories, not to an aggregated table" in err


def test_duplicated_rows_and_cells_warned(tmp_path, capsys):
    fd = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)
    rng = np.random.default_rng(2)
    rows = ["x,t,density,flow"]
    for i in range(200):
        k = rng.uniform(0.05, 0.7) * 0.8
        rows.append(f"{50 * (i % 10)},{60 * (i // 10)},{k * 1e3:.4f},{fd.Q(k) * 3600:.3f}")
    rows += rows[5:8]            # three exact duplicates
    rows.append("0,0,100,5000")  # another row for the cell (0, 0)
    p = tmp_path / "dup.csv"
    p.write_text("\n".join(rows) + "\n")
    rc, out, err = _run([p, "--format", "aggregated", "--density-unit", "veh/km", "--flow-unit", "veh/h",
                         "--n-lanes", 6, "--json"], capsys)
    notes = json.loads(out)["data"]["notes"]
    assert rc == 0 and any("3 rows repeat an earlier row exactly" in n for n in notes)
    assert any("4 rows repeat the (x, t) of an earlier row" in n for n in notes)
