"""Training and evaluation of the kernel operators (NO, PINO, PINN).

Recipe (float64, CPU by default, device an argument, seeded torch.Generator):
1. Adam with cosine learning-rate decay; each step takes `batch_params` samples and `batch_points`
   triangle nodes shared by the batch (the DeepONet trunk is evaluated once per step).
   Data loss = mean squared error of the standardized shape S = K / max|K| (both channels) plus that of
   the standardized log amplitude log max|K|.
   PINO / PINN add `physics_weight` x physics loss (models.operators.physics) on `physics_params`
   parameter points drawn uniformly in the box (PINO; the PINN uses its one parameter value) and
   `physics_points` random collocation points of the triangle.
2. L-BFGS polish (strong Wolfe) on a fixed large batch of data (and collocation) points.

Evaluation: the kernels on the full (N+1)(N+2)/2 node triangle of each held-out sample; per sample
the max abs error relative to that sample's max|K| (the accuracy criterion), plus absolute errors.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from .box import ParameterBox
from .datasets import KernelDataset, triangle_nodes
from .deeponet import KernelDeepONet, KernelPINN
from .physics import physics_loss, triangle_points


@dataclass(frozen=True)
class KernelTrainConfig:
    seed: int = 0
    adam_steps: int = 6000
    lr: float = 2e-3
    lr_final: float = 1e-5
    batch_params: int = 64
    batch_points: int = 512
    lbfgs_steps: int = 400
    lbfgs_params: int = 384
    lbfgs_points: int = 1024
    lbfgs_rounds: int = 1
    lbfgs_schedule: tuple = ()  # if given: iterations of each L-BFGS round (overrides steps x rounds)
    amp_polish_steps: int = 500
    hard_sample_weighting: bool = False
    linear_loss_weight: float = 0.0
    physics_weight: float = 0.0
    physics_params: int = 32
    physics_points: int = 256
    data_fraction: float = 1.0
    time_limit_s: float | None = None
    net: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def set_threads(n: int | None = None) -> None:
    """torch intra-op threads: n, or the number of CPU cores (at most 4)."""
    import os  # noqa: PLC0415

    torch.set_num_threads(n or min(4, os.cpu_count() or 1))


def _tensors(ds: KernelDataset, dtype, device):
    p = torch.as_tensor(ds.params, dtype=dtype, device=device)
    kw = torch.as_tensor(ds.Kw, dtype=dtype, device=device)
    kv = torch.as_tensor(ds.Kv, dtype=dtype, device=device)
    amp = torch.maximum(kw.abs().amax(1), kv.abs().amax(1))
    return p, torch.log(amp), kw / amp[:, None], kv / amp[:, None]


def data_subset(n: int, fraction: float, seed: int) -> np.ndarray:
    """Indices of a seeded random fraction of n samples (at least 2)."""
    if not (0.0 < fraction <= 1.0):
        raise ValueError(f"data fraction must lie in (0, 1], got {fraction}")
    m = max(2, int(round(fraction * n)))
    return np.sort(np.random.default_rng(seed + 7919).permutation(n)[:m])


def _box_sampler(box: ParameterBox, gen: torch.Generator, dtype, device):
    lo = torch.as_tensor(box.lo, dtype=dtype, device=device)
    hi = torch.as_tensor(box.hi, dtype=dtype, device=device)
    return lambda n: lo + (hi - lo) * torch.rand(n, 3, generator=gen, dtype=dtype).to(device)


def train_kernel_operator(train: KernelDataset, cfg: KernelTrainConfig, box: ParameterBox,
                          net: torch.nn.Module | None = None, device: str = "cpu", dtype=torch.float64,
                          progress: bool = True, log_every: int = 500, pinn_params: np.ndarray | None = None):
    """Train a KernelDeepONet (or, with pinn_params = one parameter row, a KernelPINN). Returns (net, history)."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    idx = data_subset(train.n, cfg.data_fraction, cfg.seed) if pinn_params is None else np.arange(train.n)
    P, LA, SW, SV = _tensors(train.subset(idx), dtype, device)
    xi, si = train.nodes
    nodes = torch.as_tensor(np.stack([xi, si], 1), dtype=dtype, device=device)
    L = train.L
    if net is None:
        if pinn_params is None:
            net = KernelDeepONet(**cfg.net)
        else:
            net = KernelPINN(**cfg.net)
    net = net.to(device=device, dtype=dtype)
    if pinn_params is None:
        net.set_normalization(P, LA, SW, SV)
        sample_phys = _box_sampler(box, gen, dtype, device)
    else:
        with torch.no_grad():
            net.params.copy_(torch.as_tensor(pinn_params, dtype=dtype))
            net.a_mean.copy_(LA.mean())
            net.y_mean.copy_(torch.stack([SW.mean(), SV.mean()]))
            net.y_std.copy_(torch.stack([SW.std(), SV.std()]).clamp_min(0.1))
        p_one = torch.as_tensor(pinn_params, dtype=dtype, device=device)[None]
        sample_phys = lambda n: p_one.expand(1, 3)  # noqa: E731
    la_n = (LA - getattr(net, "a_mean", 0.0)) / getattr(net, "a_std", torch.ones((), dtype=dtype))
    ys = net.y_std

    def data_loss(bi, pj):
        pts = nodes[pj]
        tw, tv = SW[bi][:, pj], SV[bi][:, pj]
        if pinn_params is None:
            a, s = net.shape_std(P[bi], pts)
            la_loss = ((a - la_n[bi]) ** 2).mean()
            g = (net.transform(torch.stack([tw, tv], -1)) - net.y_mean) / ys
        else:
            s = (net.shape(pts)[None] - net.y_mean) / net.y_std
            la_loss = torch.zeros((), dtype=dtype)
            g = (torch.stack([tw, tv], -1) - net.y_mean) / ys
        loss = ((s - g) ** 2).mean() * 2.0 + la_loss
        if cfg.linear_loss_weight > 0 and pinn_params is None:
            # the accuracy criterion is linear: |K - K_ref| / max|K| = |S - S_ref| (+ amplitude error)
            S_pred = net.untransform(net.y_mean + net.y_std * s)
            loss = loss + cfg.linear_loss_weight * (((S_pred[..., 0] - tw) / lin_sd[0]) ** 2).mean() \
                + cfg.linear_loss_weight * (((S_pred[..., 1] - tv) / lin_sd[1]) ** 2).mean()
        return loss

    n_data, n_nodes = P.shape[0], nodes.shape[0]
    lin_sd = torch.stack([SW.std(), SV.std()]).clamp_min(0.1)
    if cfg.hard_sample_weighting:
        # data-driven emphasis: samples whose (transformed) shape varies most are drawn more often
        if pinn_params is None:
            G = net.transform(torch.stack([SW, SV], -1))
            rng = (G.amax(1) - G.amin(1)).sum(-1)
        else:
            rng = torch.ones(n_data, dtype=dtype)
        p_draw = (1.0 + rng / rng.mean()).cpu()
        draw = lambda k: torch.multinomial(p_draw, k, replacement=True, generator=gen).to(device)  # noqa: E731
    else:
        draw = lambda k: torch.randint(n_data, (k,), generator=gen).to(device)  # noqa: E731
    hist = {"step": [], "loss": [], "data": [], "physics": [], "time_s": []}
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm  # noqa: PLC0415
        bar = tqdm(total=cfg.adam_steps, desc="adam", unit="step", mininterval=2.0)
    step = -1
    for step in range(cfg.adam_steps):
        frac = step / max(cfg.adam_steps - 1, 1)
        lr = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * frac))
        for g in opt.param_groups:
            g["lr"] = lr
        bi = draw(min(cfg.batch_params, n_data))
        pj = torch.randint(n_nodes, (min(cfg.batch_points, n_nodes),), generator=gen).to(device)
        ld = data_loss(bi, pj)
        loss = ld
        lp = torch.zeros(())
        if cfg.physics_weight > 0:
            pp = sample_phys(cfg.physics_params)
            cp = triangle_points(cfg.physics_points, gen, dtype).to(device)
            lp, _ = physics_loss(net, pp, cp, L)
            loss = loss + cfg.physics_weight * lp
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if bar:
            bar.update()
        if step % log_every == 0 or step == cfg.adam_steps - 1:
            hist["step"].append(step)
            hist["loss"].append(float(loss.detach()))
            hist["data"].append(float(ld.detach()))
            hist["physics"].append(float(lp.detach()))
            hist["time_s"].append(time.perf_counter() - t0)
            if bar:
                bar.set_postfix(loss=f"{float(loss.detach()):.2e}")
        if cfg.time_limit_s and time.perf_counter() - t0 > cfg.time_limit_s:
            break
    if bar:
        bar.close()
    hist["adam_steps_done"] = step + 1
    schedule = list(cfg.lbfgs_schedule) or ([cfg.lbfgs_steps] * cfg.lbfgs_rounds if cfg.lbfgs_steps > 0 else [])
    for n_iter in schedule:
        if cfg.hard_sample_weighting:
            bi = torch.multinomial(p_draw, min(cfg.lbfgs_params, n_data), replacement=False, generator=gen).to(device)
        else:
            bi = torch.randperm(n_data, generator=gen)[:cfg.lbfgs_params].to(device)
        pj = torch.randperm(n_nodes, generator=gen)[:cfg.lbfgs_points].to(device)
        if cfg.physics_weight > 0:
            pp = sample_phys(max(cfg.physics_params, 64) if pinn_params is None else 1)
            cp = triangle_points(max(cfg.physics_points, 512), gen, dtype).to(device)
        lb = torch.optim.LBFGS(net.parameters(), lr=1.0, max_iter=int(n_iter), history_size=50,
                               line_search_fn="strong_wolfe", tolerance_grad=1e-12, tolerance_change=1e-16)

        def closure():
            lb.zero_grad(set_to_none=True)
            loss = data_loss(bi, pj)
            if pinn_params is None:  # the amplitude head sees every sample (cheap)
                loss = loss + ((net.log_amplitude(P) - LA) / net.a_std).pow(2).mean()
            if cfg.physics_weight > 0:
                loss = loss + cfg.physics_weight * physics_loss(net, pp, cp, L)[0]
            loss.backward()
            return loss

        lstart = lb.step(closure)
        hist.setdefault("lbfgs_rounds", []).append({"start": float(lstart.detach()),
                                                    "final": float(closure().detach())})
    if pinn_params is None and cfg.amp_polish_steps > 0:
        # the amplitude head alone, full batch: log max|K| is a smooth function of the parameters
        amp_params = list(net.amp.parameters())
        others = [q for q in net.parameters() if all(q is not a for a in amp_params)]
        for q in others:
            q.requires_grad_(False)
        la = torch.optim.LBFGS(amp_params, lr=1.0, max_iter=cfg.amp_polish_steps, history_size=50,
                               line_search_fn="strong_wolfe", tolerance_grad=1e-14, tolerance_change=1e-18)

        def amp_closure():
            la.zero_grad(set_to_none=True)
            loss = ((net.log_amplitude(P) - LA) / net.a_std).pow(2).mean()
            loss.backward()
            return loss

        a0 = la.step(amp_closure)
        hist["amp_polish"] = {"start": float(a0.detach()), "final": float(amp_closure().detach()),
                              "max_abs_log_err": float((net.log_amplitude(P) - LA).abs().max().detach())}
        for q in others:
            q.requires_grad_(True)
    hist["train_time_s"] = time.perf_counter() - t0
    hist["n_data"] = int(n_data)
    net.eval()
    return net, hist


@torch.no_grad()
def predict_kernels(net, params: np.ndarray, N: int, device: str = "cpu", dtype=torch.float64,
                    chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Kw, Kv (n, M) on the triangle nodes of the grid x_i = i L/N for parameter rows params (n, 3)."""
    _, _, xi, si = triangle_nodes(N)
    pts = torch.as_tensor(np.stack([xi, si], 1), dtype=dtype, device=device)
    params = np.atleast_2d(np.asarray(params, dtype=float))
    out_w, out_v = [], []
    for c in range(0, len(params), chunk):
        k = net(torch.as_tensor(params[c:c + chunk], dtype=dtype, device=device), pts).cpu().numpy()
        out_w.append(k[..., 0])
        out_v.append(k[..., 1])
    return np.concatenate(out_w), np.concatenate(out_v)


def evaluate_kernel_operator(net, ds: KernelDataset, device: str = "cpu") -> dict:
    """Errors on every node of every sample of ds (see module doc)."""
    t0 = time.perf_counter()
    kw, kv = predict_kernels(net, ds.params, ds.N, device)
    infer_s = (time.perf_counter() - t0) / ds.n
    ew, ev = np.abs(kw - ds.Kw), np.abs(kv - ds.Kv)
    kmax = np.maximum(np.abs(ds.Kw).max(1), np.abs(ds.Kv).max(1))
    e_max = np.maximum(ew.max(1), ev.max(1))
    e_mean = 0.5 * (ew.mean(1) + ev.mean(1))
    rel = e_max / kmax
    worst = int(np.argmax(rel))
    return {"n": int(ds.n), "N": int(ds.N),
            "max_rel_err": float(rel.max()), "mean_rel_err_of_max": float(rel.mean()),
            "p95_rel_err": float(np.quantile(rel, 0.95)), "median_rel_err": float(np.median(rel)),
            "mean_rel_err": float((e_mean / kmax).mean()),
            "max_abs_err": float(e_max.max()), "mean_abs_err": float(e_mean.mean()),
            "max_abs_err_Kw": float(ew.max()), "max_abs_err_Kv": float(ev.max()),
            "max_abs_K": float(kmax.max()), "min_max_abs_K": float(kmax.min()),
            "worst_params": [float(v) for v in ds.params[worst]],
            "inference_s_per_sample": infer_s}
