"""Worst-case accuracy of the kernel operators over the whole box, the error map carried by
the checkpoint, and the controller's reaction to it (warning / exact fallback)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from cosim.cli import main as cosim_main  # noqa: E402
from cosim.operators.evaluation import design_points  # noqa: E402
from cosim.scenarios import get_scenario  # noqa: E402
from models.operators.control import KernelOperator, OperatorAccuracyWarning, kernel_controller  # noqa: E402
from models.operators.accuracy import grid_axes, interpolate_error, point_errors, tensor_grid, worst_case  # noqa: E402
from models.operators.box import KERNEL_BOX, OutOfBoxError, ParameterBox  # noqa: E402
from models.operators.checkpoint import load_checkpoint, save_checkpoint, shipped  # noqa: E402
from models.operators.datasets import kernel_sample, sample_box, sample_box_boundary  # noqa: E402
from models.operators.deeponet import KernelDeepONet  # noqa: E402

torch.set_num_threads(1)


class ClosedFormTimes(torch.nn.Module):
    """The exact kernels of the uniform case times (1 + eps): relative error eps everywhere."""

    def __init__(self, eps: float):
        super().__init__()
        self.eps = eps

    def forward(self, params, pts):
        l1, l2, tau = (params[:, i:i + 1] for i in range(3))
        k0 = 1.0 / (tau * (l1 + l2))
        s = pts[None, :, 1] * KERNEL_BOX.L
        kw = k0 * torch.exp(-s / (tau * l1))
        kv = -k0 * torch.ones_like(kw)
        return (1.0 + self.eps) * torch.stack([kw, kv], -1)


def test_tensor_grid_has_the_faces_and_corners_on_a_log_scale():
    box = ParameterBox((2.0, 20.0), (1.5, 25.0), (8.0, 120.0))
    P = tensor_grid(box, 9)
    assert P.shape == (729, 3)
    np.testing.assert_allclose(P.min(0), box.lo)
    np.testing.assert_allclose(P.max(0), box.hi)
    tau = grid_axes(box, 9)[2]
    np.testing.assert_allclose(np.diff(np.log(tau)), np.log(15.0) / 8)  # geometric
    corners = {tuple(p) for p in P if all(v in (lo, hi) for v, lo, hi in zip(p, box.lo, box.hi))}
    assert len(corners) == 8


def test_boundary_samples_lie_on_the_faces_and_edges():
    P = sample_box_boundary(KERNEL_BOX, 16, 4, seed=3)
    assert P.shape == (6 * 16 + 12 * 4, 3)
    on = np.isclose(P, KERNEL_BOX.lo) | np.isclose(P, KERNEL_BOX.hi)
    assert on.any(1).all()
    assert (on.sum(1)[6 * 16:] >= 2).all()
    assert all(KERNEL_BOX.contains(*p) for p in P)
    Q = sample_box(KERNEL_BOX, 256, 0, "log-sobol")
    assert all(KERNEL_BOX.contains(*p) for p in Q)
    # log-uniform: half the points below the geometric mean of lambda1
    assert abs(np.mean(Q[:, 0] < np.sqrt(2.0 * 20.0)) - 0.5) < 0.05


def test_low_corner_kernels_are_representable():
    kw, kv, cf = kernel_sample(2.0, 1.5, 8.0, 500.0, 100)
    assert np.all(kw > 0) and np.all(kv < 0) and np.all(np.isfinite(np.log(kw)))
    assert cf < 1e-4  # the solver at N = 100 vs the closed form: 3.2e-5 of max|K| at this corner (steepest)


def test_point_errors_measure_a_known_relative_error():
    P = np.array([[2.0, 1.5, 8.0], [10.0, 20.0, 60.0], [20.0, 25.0, 120.0]])
    e = point_errors(ClosedFormTimes(3e-4), P, 500.0, Ns=(50,), outlet_nx=(40,))
    np.testing.assert_allclose(e["outlet_nx40"], 3e-4, rtol=1e-9)  # against the closed form
    # against the solver: its own deviation from the closed form (largest at the steep low corner)
    np.testing.assert_allclose(e["triangle_N50"][1:], 3e-4, rtol=1e-4)
    assert abs(e["triangle_N50"][0] - 3e-4) < 2e-4
    s, emap = worst_case(ClosedFormTimes(-2e-3), KERNEL_BOX, 3, Ns=(10,), outlet_nx=(8,))
    assert s["max"] == pytest.approx(2e-3, rel=0.2) and s["n"] == 27
    assert s["per_set"]["tensor_grid_outlet_nx8"]["max"] == pytest.approx(2e-3, rel=1e-9)
    assert np.asarray(emap["errors"]).shape == (3, 3, 3)


def test_interpolated_error_is_trilinear_in_the_log_coordinates():
    box = KERNEL_BOX
    ax = grid_axes(box, 5)
    L1, L2, T = np.meshgrid(*[np.log(a) for a in ax], indexing="ij")
    E = 1e-4 * (1.0 + 2.0 * L1 - 0.5 * L2 + 0.3 * T)  # linear in the log-coordinates: reproduced exactly
    emap = {"version": 1, "axes": [a.tolist() for a in ax], "errors": E.tolist()}
    rng = np.random.default_rng(0)
    for p in sample_box(box, 20, 5, "lhs"):
        ref = 1e-4 * (1.0 + 2.0 * np.log(p[0]) - 0.5 * np.log(p[1]) + 0.3 * np.log(p[2]))
        assert interpolate_error(emap, *p) == pytest.approx(ref, rel=1e-10)
    i, j, k = rng.integers(0, 5, 3)
    assert interpolate_error(emap, ax[0][i], ax[1][j], ax[2][k]) == pytest.approx(E[i, j, k], rel=1e-12)
    with pytest.raises(ValueError, match="error map version"):
        interpolate_error(dict(emap, version=99), 5.0, 5.0, 50.0)


def _operator_with_map(tmp_path, high_below_tau: float):
    """A (untrained) DeepONet checkpoint on KERNEL_BOX whose error map reads 5e-3 for tau < high_below_tau
    and 1e-5 elsewhere."""
    net = KernelDeepONet(n_basis=2, trunk_width=8, trunk_depth=1, branch_width=8, branch_depth=1, amp_width=8,
                         amp_depth=1).double()
    ax = grid_axes(KERNEL_BOX, 5)
    E = np.where(ax[2][None, None, :] < high_below_tau, 5e-3, 1e-5) * np.ones((5, 5, 5))
    emap = {"version": 1, "axes": [a.tolist() for a in ax], "errors": E.tolist()}
    p = save_checkpoint(tmp_path / "k.pt", net, box=KERNEL_BOX.to_dict(), error_map=emap)
    return KernelOperator(*load_checkpoint(p))


def test_controller_warns_or_falls_back_where_the_measured_error_is_above_tolerance(tmp_path):
    op = _operator_with_map(tmp_path, high_below_tau=20.0)
    sumo = get_scenario("cosim/sumo/presets/sumo-strong-waves_calibration.json").model  # tau 60 s on 1000 m -> 30 s at 500 m
    fast = get_scenario("paper-nominal", tau=10.0).model  # tau 10 s at 500 m: the high-error region
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c = kernel_controller("no-kernels", sumo, operator=op)
        assert c.name == "no-kernels"
    assert op.error_at(10.0, 20.0, 10.0) == pytest.approx(5e-3)
    with pytest.warns(OperatorAccuracyWarning, match="above the tolerance 1.00e-03"):
        c = kernel_controller("no-kernels", fast, operator=op)
    assert c.name == "no-kernels"
    with warnings.catch_warnings():  # a looser tolerance accepts it
        warnings.simplefilter("error")
        kernel_controller("no-kernels", fast, operator=op, tol=1e-2)
    with pytest.warns(UserWarning, match="falling back to exact backstepping"):
        c = kernel_controller("no-kernels", fast, operator=op, fallback="exact")
    assert c.name == "no-kernels(fallback)"
    with pytest.raises(OutOfBoxError):
        kernel_controller("no-kernels", get_scenario("paper-nominal", tau=5.0).model, operator=op)
    with pytest.raises(ValueError, match="fallback must be"):
        kernel_controller("no-kernels", sumo, operator=op, fallback="maybe")


def test_cli_refuses_a_bad_operator_tolerance(capsys):
    if not shipped("no_kernels").exists():
        pytest.skip("no-kernels weights not shipped")
    assert cosim_main(["pde", "--controller", "no-kernels", "--operator-tol", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--operator-tol" in err[0]


def test_every_design_point_is_inside_the_kernel_box():
    rows = design_points()
    assert len(rows) >= 20
    outside = [r for r in rows if not r["inside"]]
    assert not outside, outside
    sumo = {r["source"].split()[1]: r for r in rows if r["source"].endswith("s)") and " design model " in r["source"]}
    assert sumo["sumo-strong-waves"]["tau"] == pytest.approx(30.0)  # 1000 m -> 500 m: tau 60 s -> 30 s
    assert sumo["sumo-ngsim"]["tau"] == pytest.approx(15.0)  # 2000 m -> 500 m: tau 60 s -> 15 s
    assert sumo["sumo-ngsim-4l"]["tau"] == pytest.approx(30.0)  # 1000 m, as strong-waves
    assert sumo["sumo-ngsim-i80"]["tau"] == pytest.approx(30.0)  # 1000 m
    assert sumo["sumo-ngsim-idm"]["tau"] == pytest.approx(30.0)  # the default scenario: 1000 m
    assert sumo["sumo-ngsim-idm-mixed"]["tau"] == pytest.approx(30.0)  # its drivers fitted on spacing and speed
    assert sumo["sumo-ngsim-idm-hov"]["tau"] == pytest.approx(30.0)  # five lanes, one of them HOV: 1000 m still
    assert sumo["sumo-ngsim-idm-hier"]["tau"] == pytest.approx(30.0)  # the HOV plant with the hierarchical drivers


# the accuracy targets: 1e-3 (NO) and 2e-3 (PINO); measured on the shipped weights: docs/operators.md
@pytest.mark.parametrize("name,limit", [("no_kernels", 1e-3), ("pino_kernels", 2e-3)])
def test_shipped_kernel_operators_carry_their_worst_case_map(name, limit):
    p = shipped(name)
    if not p.exists():
        pytest.skip(f"{name} not shipped")
    op = KernelOperator(*load_checkpoint(p))
    assert op.box == KERNEL_BOX and op.error_map is not None
    E = np.asarray(op.error_map["errors"])
    assert E.shape == (9, 9, 9)
    wc = op.info["metrics"]["worst_case"]
    assert wc["max"] <= limit and E.max() <= wc["max"]
    # the map is what the network does: re-measure two grid points
    ax = op.error_map["axes"]
    for idx in ((0, 0, 0), (8, 4, 2)):
        pt = np.array([[ax[d][idx[d]] for d in range(3)]])
        e = point_errors(op.net, pt, KERNEL_BOX.L, tuple(op.error_map["Ns"]), tuple(op.error_map["outlet_nx"]))
        assert e["max"][0] == pytest.approx(E[idx], rel=1e-6)


def test_shipped_pino_worst_case_within_twice_the_no_kernels_worst():
    """PINO (half the data) within 2x of the NO-kernels worst case (measured 1.30x, docs)."""
    if not (shipped("no_kernels").exists() and shipped("pino_kernels").exists()):
        pytest.skip("kernel operators not shipped")
    no, pino = (load_checkpoint(shipped(n))[1]["metrics"]["worst_case"]["max"] for n in ("no_kernels", "pino_kernels"))
    assert pino <= 2.0 * no and no <= 1e-3
