"""Two-step (POD) training of the kernel DeepONet, the Levenberg-Marquardt fit, the trunk-basis cache
of inference, and checkpoint refusal. Runtime: a few seconds."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from models.operators.box import PAPER_BOX  # noqa: E402
from models.operators.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402
from models.operators.datasets import KernelDataset, kernel_sample, sample_box  # noqa: E402
from models.operators.deeponet import KernelDeepONet, mlp  # noqa: E402
from models.operators.training import (KernelTrainConfig, _mlp_jacobian, evaluate_kernel_operator,  # noqa: E402
                                       lm_fit_mlp, pod_trunk_targets, train_kernel_two_step)

torch.set_num_threads(1)
TINY_NET = dict(n_basis=3, trunk_width=12, trunk_depth=2, branch_width=12, branch_depth=2, amp_width=12, amp_depth=2)


def _ds(n, seed, N=12, method="sobol"):
    P = sample_box(PAPER_BOX, n, seed, method)
    out = [kernel_sample(*p, PAPER_BOX.L, N) for p in P]
    return KernelDataset(P, np.stack([o[0] for o in out]), np.stack([o[1] for o in out]), PAPER_BOX.L, N, {})


def test_mlp_jacobian_matches_autograd():
    torch.manual_seed(0)
    f = mlp(3, 4, 5, 2).double()
    X = torch.randn(7, 3, dtype=torch.float64)
    out, J = _mlp_jacobian(f, X)
    assert torch.allclose(out, f(X))
    params = dict(f.named_parameters())
    jac = torch.func.jacrev(lambda p: torch.func.functional_call(f, p, (X,)))(params)
    ref = torch.cat([jac[n].reshape(7, 4, -1) for n, _ in f.named_parameters()], 2)
    assert torch.allclose(J, ref, atol=1e-13)


def test_levenberg_marquardt_fits_a_smooth_function_to_high_precision():
    torch.manual_seed(0)
    X = torch.rand(200, 2, dtype=torch.float64) * 2 - 1
    Y = torch.stack([torch.exp(0.7 * X[:, 0]) - X[:, 1] ** 2, X[:, 0] * X[:, 1]], 1)
    f = mlp(2, 2, 10, 2).double()
    h = lm_fit_mlp(f, X, Y, iters=150)
    assert h["final"] < 1e-8 * h["start"], h
    with torch.no_grad():
        assert float((f(X) - Y).abs().max()) < 1e-3


def test_pod_of_uniform_coefficient_log_shapes_is_rank_two_and_zero():
    """log |S_w| = -(s/L) L/(tau lambda1) is rank one plus the constant; S_v = -1 has no variation."""
    ds = _ds(64, 1)
    net = KernelDeepONet(**TINY_NET).double()
    kw, kv = torch.as_tensor(ds.Kw), torch.as_tensor(ds.Kv)
    amp = torch.maximum(kw.abs().amax(1), kv.abs().amax(1))
    sw, sv = kw / amp[:, None], kv / amp[:, None]
    net.set_normalization(torch.as_tensor(ds.params), torch.log(amp), sw, sv)
    G = (net.transform(torch.stack([sw, sv], -1)) - net.y_mean) / net.y_std
    xi, si = ds.nodes
    Y, ranks, _ = pod_trunk_targets(G, torch.as_tensor(np.stack([xi, si], 1)), 3)
    assert ranks == [2, 0]
    # the targets are orthogonal functions (scaled): their Gram matrix is diagonal
    gram = Y[:, :3].T @ Y[:, :3]
    assert torch.allclose(gram - torch.diag(gram.diagonal()), torch.zeros(3, 3, dtype=torch.float64), atol=1e-8)


def _tiny_two_step(seed, **kw):
    cfg = KernelTrainConfig(seed=seed, method="two-step", trunk_steps=40, branch_steps=40, amp_polish_steps=40,
                            trunk_points=60, net=TINY_NET, **kw)
    return train_kernel_two_step(_ds(48, 2), cfg, PAPER_BOX, progress=False)


def test_two_step_training_is_accurate_reproducible_and_seeded():
    net, hist = _tiny_two_step(0)
    net2, _ = _tiny_two_step(0)
    net3, _ = _tiny_two_step(1)
    flat = lambda n: torch.cat([p.detach().flatten() for p in n.parameters()])  # noqa: E731
    assert torch.equal(flat(net), flat(net2))
    assert not torch.equal(flat(net), flat(net3))
    assert hist["pod"]["ranks"] == [2, 0]
    m = evaluate_kernel_operator(net, _ds(16, 9, method="lhs"))  # held out
    assert m["max_rel_err"] < 0.1, m  # 48 samples, tiny nets (untrained: order one)


def test_two_step_physics_finetune_runs_and_keeps_the_fit():
    net, hist = _tiny_two_step(0, physics_weight=1.0, finetune_steps=10, physics_params=8, physics_points=32)
    assert hist["finetune"]["final"] <= hist["finetune"]["start"]
    assert set(hist["finetune"]["physics_parts"]) == {"pde_w", "pde_v", "bc_diag", "bc_inlet"}
    assert evaluate_kernel_operator(net, _ds(16, 9, method="lhs"))["max_rel_err"] < 0.1


def test_trunk_cache_equals_uncached_inference_and_follows_weight_changes(tmp_path):
    from models.operator_control import KernelOperator

    net, _ = _tiny_two_step(0)
    p = save_checkpoint(tmp_path / "k.pt", net, box=PAPER_BOX.to_dict())
    net2, info = load_checkpoint(p)
    op = KernelOperator(net2, info)
    args = (7.0, 13.0, 45.0)
    i, j = np.tril_indices(21)
    pts = torch.as_tensor(np.stack([i / 20, j / 20], 1), dtype=torch.float64)
    with torch.no_grad():
        ref = net2(torch.tensor([args], dtype=torch.float64), pts)[0].numpy()
    for _ in range(2):  # first call fills the cache, the second reads it
        k = op.kernels(*args, N=20)
        assert np.array_equal(k.Kw[i, j], ref[:, 0]) and np.array_equal(k.Kv[i, j], ref[:, 1])
    assert ("triangle", 20) in net2._basis_cache
    s = np.linspace(0.0, 500.0, 11)
    kw, kv = op.outlet(*args, s)
    kw2, kv2 = op.outlet(*args, s)
    assert np.array_equal(kw, kw2) and np.array_equal(kv, kv2)
    with torch.no_grad():
        ref_o = net2(torch.tensor([args], dtype=torch.float64),
                     torch.as_tensor(np.stack([np.ones(11), s / 500.0], 1)))[0].numpy()
    assert np.array_equal(kw, ref_o[:, 0])
    with torch.no_grad():  # a changed trunk weight invalidates the cache
        next(net2.trunk.parameters()).add_(0.1)
        ref2 = net2(torch.tensor([args], dtype=torch.float64), pts)[0].numpy()
    assert not np.allclose(ref2, ref)
    assert np.array_equal(op.kernels(*args, N=20).Kw[i, j], ref2[:, 0])


def test_corrupted_and_truncated_checkpoints_are_refused(tmp_path):
    net = KernelDeepONet(**TINY_NET).double()
    p = save_checkpoint(tmp_path / "k.pt", net, box=PAPER_BOX.to_dict())
    data = p.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "trunc.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint at all")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
