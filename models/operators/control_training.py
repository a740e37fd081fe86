"""Training of the NO-control laws (float64, seeded; Adam with cosine decay, then L-BFGS).

- train_sequence_operator: the paper's law, lambda2 -> U(t_k) = q_out(t_k) - q* (veh/s) of the exact
  backstepping closed loop for one initial condition (data: one sequence per lambda2).
- train_feedback_operator: (lambda1, lambda2, tau; w(x_i, t), z(x_i, t)) -> U(t) = q_out(t) - q*
  (data: every sampled step of exact-backstepping closed loops over varied parameters and initial conditions).
Loss: mean squared error in units of the training standard deviation of U.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tqdm import tqdm

from .deeponet import FeedbackOperator, SequenceDeepONet


@dataclass(frozen=True)
class ControlTrainConfig:
    seed: int = 0
    adam_steps: int = 4000
    lr: float = 2e-3
    lr_final: float = 1e-5
    batch: int = 256
    lbfgs_steps: int = 300
    net: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def _fit(net, loss_fn, n: int, cfg: ControlTrainConfig, gen: torch.Generator, progress: bool, desc: str):
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    bar = None
    if progress:
        bar = tqdm(total=cfg.adam_steps, desc=desc, unit="step", mininterval=2.0)
    t0 = time.perf_counter()
    hist = {"step": [], "loss": []}
    for step in range(cfg.adam_steps):
        frac = step / max(cfg.adam_steps - 1, 1)
        for g in opt.param_groups:
            g["lr"] = cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * frac))
        bi = torch.randint(n, (min(cfg.batch, n),), generator=gen)
        loss = loss_fn(bi)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if bar:
            bar.update()
        if step % max(cfg.adam_steps // 10, 1) == 0:
            hist["step"].append(step)
            hist["loss"].append(float(loss.detach()))
    if bar:
        bar.close()
    if cfg.lbfgs_steps > 0:
        allb = torch.arange(n)
        lb = torch.optim.LBFGS(net.parameters(), lr=1.0, max_iter=cfg.lbfgs_steps, history_size=50,
                               line_search_fn="strong_wolfe", tolerance_grad=1e-12, tolerance_change=1e-16)

        def closure():
            lb.zero_grad(set_to_none=True)
            loss = loss_fn(allb)
            loss.backward()
            return loss

        lb.step(closure)
        hist["lbfgs_final_loss"] = float(closure().detach())
    hist["train_time_s"] = time.perf_counter() - t0
    net.eval()
    return net, hist


def train_sequence_operator(lambda2: np.ndarray, t: np.ndarray, U: np.ndarray, cfg: ControlTrainConfig,
                            progress: bool = True):
    """lambda2 (n,) m/s, t (n_t,) s, U (n, n_t) veh/s -> (SequenceDeepONet, history)."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    dt = torch.float64
    l2 = torch.as_tensor(lambda2, dtype=dt)
    tt = torch.as_tensor(t, dtype=dt)
    Ut = torch.as_tensor(U, dtype=dt)
    net = SequenceDeepONet(T=float(t[-1]), **cfg.net).to(dt)
    with torch.no_grad():
        net.l_mean.copy_(l2.mean())
        net.l_std.copy_(l2.std().clamp_min(1e-6))
        net.u_mean.copy_(Ut.mean())
        net.u_std.copy_(Ut.std().clamp_min(1e-12))

    def loss_fn(bi):
        return (((net(l2[bi], tt) - Ut[bi]) / net.u_std) ** 2).mean()

    return _fit(net, loss_fn, len(l2), cfg, gen, progress, "no-control-paper")


def train_feedback_operator(params: np.ndarray, W: np.ndarray, Z: np.ndarray, U: np.ndarray,
                            cfg: ControlTrainConfig, progress: bool = True):
    """params (n, 3), W, Z (n, S) Riemann fields on S sensors, U (n,) veh/s -> (FeedbackOperator, history)."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    dt = torch.float64
    P = torch.as_tensor(params, dtype=dt)
    Wt, Zt, Ut = (torch.as_tensor(a, dtype=dt) for a in (W, Z, U))
    net = FeedbackOperator(n_sensors=W.shape[1], **cfg.net).to(dt)
    with torch.no_grad():
        lp = torch.log(P)
        net.p_mean.copy_(lp.mean(0))
        net.p_std.copy_(lp.std(0).clamp_min(1e-6))
        net.f_std.copy_(torch.stack([Wt.std(), Zt.std()]).clamp_min(1e-12))
        net.u_std.copy_(Ut.std().clamp_min(1e-12))

    def loss_fn(bi):
        return (((net(P[bi], Wt[bi], Zt[bi]) - Ut[bi]) / net.u_std) ** 2).mean()

    return _fit(net, loss_fn, len(Ut), cfg, gen, progress, "no-control-feedback")
