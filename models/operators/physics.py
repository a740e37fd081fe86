"""Physics residuals of the kernel equations (SPEC section 2, corrected), by automatic differentiation.

On the triangle 0 <= s <= x <= L, with v* = lambda1 and c(s) = -(1/tau) exp(-s/(tau v*)):

    lambda2 Kw_x - lambda1 Kw_s = c(s) Kv,      Kv_x + Kv_s = 0,
    Kw(x, x) = -c(x)/(lambda1 + lambda2),       Kv(x, 0) = -Kw(x, 0).

The networks write K = A(p) S(x/L, s/L; p) with A = max|K| (learned) and S of order one. The residuals
are made dimensionless by dividing the equations by A/tau (first), A/L (second) and A (boundary
conditions), with xi = x/L, sigma = s/L:

    r_w  = (tau/L)(lambda2 S_w,xi - lambda1 S_w,sigma) + exp(-sigma L/(tau lambda1)) S_v
    r_v  = S_v,xi + S_v,sigma
    b_d  = S_w(xi, xi) - exp(-xi L/(tau lambda1)) / (tau (lambda1 + lambda2) A)
    b_0  = S_v(xi, 0) + S_w(xi, 0)

loss_physics = mean(r_w^2) + mean(r_v^2) + mean(b_d^2) + mean(b_0^2) (equal weights).
"""

from __future__ import annotations

import torch


def triangle_points(n: int, generator: torch.Generator, dtype=torch.float64) -> torch.Tensor:
    """n uniform random points (x/L, s/L) with s <= x (fold of the unit square)."""
    u = torch.rand(n, 2, generator=generator, dtype=dtype)
    return torch.stack([u.max(1).values, u.min(1).values], dim=1)


def kernel_residuals(net, params: torch.Tensor, pts: torch.Tensor, L: float) -> dict[str, torch.Tensor]:
    """Dimensionless residuals (see module doc) for params (B, 3) at interior points pts (P, 2) and at
    boundary points with the same x/L. Returns tensors of shape (B, P)."""
    l1, l2, tau = params[:, 0:1], params[:, 1:2], params[:, 2:3]
    S, S_x, S_s, log_a = net.shape_with_grads(params, pts)
    sig = pts[None, :, 1]
    r_w = (tau / L) * (l2 * S_x[..., 0] - l1 * S_s[..., 0]) + torch.exp(-sig * L / (tau * l1)) * S[..., 1]
    r_v = S_x[..., 1] + S_s[..., 1]
    xi = pts[:, 0]
    diag = torch.stack([xi, xi], dim=1)
    inlet = torch.stack([xi, torch.zeros_like(xi)], dim=1)
    Sd = _shape(net, params, diag)
    S0 = _shape(net, params, inlet)
    A = torch.exp(log_a)[:, None]
    b_d = Sd[..., 0] - torch.exp(-xi[None] * L / (tau * l1)) / (tau * (l1 + l2) * A)
    b_0 = S0[..., 1] + S0[..., 0]
    return {"pde_w": r_w, "pde_v": r_v, "bc_diag": b_d, "bc_inlet": b_0}


def _shape(net, params, pts):
    if hasattr(net, "shape_std"):
        return net.shape(params, pts)
    return net.shape(pts)[None].expand(params.shape[0], -1, -1)


def physics_loss(net, params: torch.Tensor, pts: torch.Tensor, L: float) -> tuple[torch.Tensor, dict]:
    r = kernel_residuals(net, params, pts, L)
    parts = {k: (v ** 2).mean() for k, v in r.items()}
    return sum(parts.values()), {k: float(v.detach()) for k, v in parts.items()}
