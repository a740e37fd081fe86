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
    from models.operators.control import KernelOperator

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


def test_hard_s0_net_has_unit_w_shape_at_s0_and_consistent_derivatives():
    """hard_s0: log|S_w| = sd_w (s/L)(b_w . t_w + beta_w), so S_w(x, 0) = 1 for any weights and
    parameters; the forward-mode derivatives of shape_with_grads match finite differences."""
    torch.manual_seed(3)
    net = KernelDeepONet(**TINY_NET, hard_s0=True).double()
    with torch.no_grad():
        for q in net.parameters():
            q.add_(0.3 * torch.randn_like(q))
        net.y_std.fill_(2.0)
        net.y_sign.copy_(torch.tensor([1.0, -1.0]))
    P = torch.tensor([[3.5, 4.0, 30.0], [12.0, 20.0, 90.0]], dtype=torch.float64)
    x = torch.linspace(0.0, 1.0, 9, dtype=torch.float64)
    S0 = net.shape(P, torch.stack([x, torch.zeros_like(x)], 1))
    assert torch.equal(S0[..., 0], torch.ones_like(S0[..., 0]))
    assert not torch.allclose(S0[..., 1], -torch.ones_like(S0[..., 1]))  # only the w channel is constrained
    pts = torch.tensor([[0.7, 0.2], [0.4, 0.35], [0.9, 0.6]], dtype=torch.float64)
    S, S_x, S_s, _ = net.shape_with_grads(P, pts)
    assert torch.allclose(S, net.shape(P, pts))
    h = 1e-6
    for d, D in ((0, S_x), (1, S_s)):
        e = torch.zeros(2, dtype=torch.float64)
        e[d] = h
        fd = (net.shape(P, pts + e) - net.shape(P, pts - e)) / (2 * h)
        assert torch.allclose(D, fd, rtol=1e-6, atol=1e-8), (d, D, fd)


def test_levenberg_marquardt_with_output_factors_and_linear_least_squares():
    from models.operators.training import _fit_linear

    torch.manual_seed(1)
    X = torch.rand(300, 2, dtype=torch.float64)
    F = torch.stack([X[:, 1], torch.ones(300, dtype=torch.float64)], 1)  # factor s on the first output
    Y = torch.stack([X[:, 1] * torch.cos(X[:, 0]), X[:, 0] - X[:, 1]], 1)
    f = mlp(2, 2, 10, 2).double()
    h = lm_fit_mlp(f, X, Y, iters=120, out_scale=F)
    assert h["final"] < 1e-8 * h["start"], h
    with torch.no_grad():
        assert float((f(X) * F - Y).abs().max()) < 1e-3
    lin = torch.nn.Linear(2, 2).double()
    Z = torch.stack([2 * X[:, 0] - X[:, 1] + 0.5, -X[:, 1]], 1)
    out = _fit_linear(lin, X, Z)
    assert torch.allclose(out, Z, atol=1e-12) and torch.allclose(lin.weight, torch.tensor([[2.0, -1.0], [0.0, -1.0]],
                                                                                          dtype=torch.float64))


def test_two_step_with_hard_s0_and_skip_paths():
    """The recipe's options (KERNEL_NET): S_w(x, 0) = 1 built in, linear paths fitted by least squares
    beside the amplitude and branch nets; POD of the w channel is then rank one (the closed form's
    log|S_w| / (s/L) does not depend on x, s)."""
    cfg = KernelTrainConfig(seed=0, method="two-step", trunk_steps=40, branch_steps=40, amp_polish_steps=40,
                            trunk_points=60, net=dict(TINY_NET, hard_s0=True, skip=True))
    net2, hist2 = train_kernel_two_step(_ds(48, 2), cfg, PAPER_BOX, progress=False)
    assert hist2["pod"]["ranks"] == [1, 0]
    held = _ds(16, 9, method="lhs")
    m2 = evaluate_kernel_operator(net2, held)
    # 48 samples, tiny nets, 40 steps: the linear paths let the nets interpolate the few samples (0.18 here
    # against 0.06 without skip; with the 2528 samples of box-train they cut the worst case, docs); untrained: order one
    assert m2["max_rel_err"] < 0.3, m2
    x = torch.linspace(0, 1, 5, dtype=torch.float64)
    with torch.no_grad():
        S0 = net2.shape(torch.as_tensor(held.params), torch.stack([x, 0 * x], 1))[..., 0]
    assert torch.equal(S0, torch.ones_like(S0))
