"""Networks: MLP, the kernel DeepONet, the PINN and the control-law operators.

KernelDeepONet maps the parameters p = (lambda1, lambda2, tau) (L fixed by the training box) to the
kernels on any points (x/L, s/L) of the triangle s <= x (discretization-free):

    amp(p~) -> a,  branch(p~) -> (b_w[1..K], b_v[1..K])     p~ = standardized log-parameters
    trunk(2 x/L - 1, 2 s/L - 1) -> (t_w[1..K], t_v[1..K])
    g_c(x, s; p) = sum_k b_ck t_ck + beta_c                         c in {w, v}
    (hard_s0=True: g_w = (s/L) (sum_k b_wk t_wk + beta_w) and mu_w = 0, so that log|S_w| = 0,
     S_w(x, 0) = 1, holds by construction: the closed form's Kw(x, 0) = max|K|)
    G_c = mu_c + sd_c g_c                                           transformed shape
    S_c = G_c                  (target="linear")                    shape S = K / max|K|
    S_c = sign_c exp(G_c)      (target="log")
    K_c(x, s; p) = exp(mu_a + sd_a a) S_c(x, s; p)                 kernel, 1/m

The amplitude head a learns log max|K| of each sample and the shape S = K / max|K| (per sample, from
the data); with target="log" the network learns log |S_c| and the sign sign_c of each channel, which
must be constant over the training set (it is refused otherwise). The means and standard deviations
(mu, sd) of the log-parameters, the log amplitude and each (transformed) shape channel are
training-set statistics (buffers saved with the weights). Nothing divides by the analytic kernel.
"""

from __future__ import annotations

import math

import torch
from torch import nn

ACTIVATIONS = {"tanh": nn.Tanh, "silu": nn.SiLU, "gelu": nn.GELU}


def mlp(n_in: int, n_out: int, width: int, depth: int, activation: str = "tanh") -> nn.Sequential:
    if activation not in ACTIVATIONS:
        raise ValueError(f"unknown activation {activation!r}; allowed: {', '.join(ACTIVATIONS)}")
    layers, d = [], n_in
    for _ in range(depth):
        layers += [nn.Linear(d, width), ACTIVATIONS[activation]()]
        d = width
    layers.append(nn.Linear(d, n_out))
    return nn.Sequential(*layers)


class KernelDeepONet(nn.Module):
    """DeepONet for the backstepping kernels: parameters -> (Kw, Kv)(x/L, s/L)."""

    kind = "kernel-deeponet"

    def __init__(self, n_params: int = 3, n_basis: int = 48, branch_width: int = 96, branch_depth: int = 3,
                 trunk_width: int = 96, trunk_depth: int = 3, activation: str = "tanh",
                 target: str = "log", amp_width: int = 64, amp_depth: int = 3, skip: bool = False,
                 hard_s0: bool = False):
        super().__init__()
        if target not in ("log", "linear"):
            raise ValueError(f"unknown target transform {target!r}; allowed: log, linear")
        self.config = dict(n_params=n_params, n_basis=n_basis, branch_width=branch_width,
                           branch_depth=branch_depth, trunk_width=trunk_width, trunk_depth=trunk_depth,
                           activation=activation, target=target, amp_width=amp_width, amp_depth=amp_depth,
                           skip=skip, hard_s0=hard_s0)
        if hard_s0 and target != "log":
            raise ValueError("hard_s0 (S_w(x, 0) = 1 built in) needs target='log'")
        self.target = target
        self.hard_s0 = bool(hard_s0)
        self.n_basis = n_basis
        self.branch = mlp(n_params, 2 * n_basis, branch_width, branch_depth, activation)
        self.amp = mlp(n_params, 1, amp_width, amp_depth, activation)
        # skip=True: linear paths beside the amplitude and branch nets (log max|K| is close to linear in
        # the log-parameters, so the nets only fit the remainder)
        self.amp_lin = nn.Linear(n_params, 1) if skip else None
        self.branch_lin = nn.Linear(n_params, 2 * n_basis) if skip else None
        self.trunk = mlp(2, 2 * n_basis, trunk_width, trunk_depth, activation)
        self.beta = nn.Parameter(torch.zeros(2))
        self._basis_cache: dict = {}  # trunk basis per point set (basis_cached)
        for nm, shape in (("p_mean", (n_params,)), ("p_std", (n_params,)), ("a_mean", ()), ("a_std", ()),
                          ("y_mean", (2,)), ("y_std", (2,)), ("y_sign", (2,))):
            self.register_buffer(nm, torch.zeros(shape) if "mean" in nm else torch.ones(shape))

    # ---- normalization -------------------------------------------------------------------------
    @torch.no_grad()
    def set_normalization(self, params: torch.Tensor, log_amp: torch.Tensor, shape_w: torch.Tensor,
                          shape_v: torch.Tensor, std_floor: float = 0.1) -> None:
        """Statistics of the training set: log-parameters, log max|K| and the two (transformed) shape
        channels; standard deviations of the linear shapes are floored at std_floor so that a
        near-constant channel is not blown up."""
        lp = torch.log(params)
        self.p_mean.copy_(lp.mean(0))
        self.p_std.copy_(lp.std(0).clamp_min(1e-6))
        self.a_mean.copy_(log_amp.mean())
        self.a_std.copy_(log_amp.std().clamp_min(1e-6))
        if self.target == "log":
            for c, sh in enumerate((shape_w, shape_v)):
                sg = torch.sign(sh.mean())
                if not bool((sg * sh > 0).all()):
                    raise ValueError(f"target='log' needs a kernel channel of constant sign; channel {'wv'[c]} "
                                     "changes sign in the training data: use target='linear'")
                self.y_sign[c] = sg
        g = self.transform(torch.stack([shape_w, shape_v], -1))
        self.y_mean.copy_(g.mean((0, 1)))
        self.y_std.copy_(g.std((0, 1)).clamp_min(std_floor))
        if self.hard_s0:  # log|S_w| = sd_w (s/L) (b_w . t_w + beta_w): no offset, zero at s = 0
            self.y_mean[0] = 0.0

    def transform(self, S: torch.Tensor) -> torch.Tensor:
        """Physical shape S (..., 2) -> transformed G (log |S| or S)."""
        return torch.log(S * self.y_sign) if self.target == "log" else S

    def untransform(self, G: torch.Tensor) -> torch.Tensor:
        return self.y_sign * torch.exp(G) if self.target == "log" else G

    def normalization(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("p_mean", "p_std", "a_mean", "a_std", "y_mean", "y_std",
                                                       "y_sign")}

    # ---- forward -------------------------------------------------------------------------------
    def encode(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Branch outputs: standardized log amplitude (B,), coefficients b_w, b_v (B, K)."""
        p = (torch.log(params) - self.p_mean) / self.p_std
        h = self.branch(p)
        if self.branch_lin is not None:
            h = h + self.branch_lin(p)
        K = self.n_basis
        return self._amp(p), h[:, :K], h[:, K:]

    def _amp(self, p: torch.Tensor) -> torch.Tensor:
        a = self.amp(p)[:, 0]
        return a + self.amp_lin(p)[:, 0] if self.amp_lin is not None else a

    def basis_factor(self, pts: torch.Tensor) -> torch.Tensor:
        """(P, 2 K) factors of the trunk outputs: s/L on the w functions with hard_s0, else one."""
        one = torch.ones(pts.shape[0], self.n_basis, dtype=pts.dtype, device=pts.device)
        return torch.cat([pts[:, 1:2] * one if self.hard_s0 else one, one], 1)

    def _basis_all(self, pts: torch.Tensor) -> torch.Tensor:
        t = self.trunk(2.0 * pts - 1.0)
        return t * self.basis_factor(pts) if self.hard_s0 else t

    def basis(self, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        t = self._basis_all(pts)
        return t[:, :self.n_basis], t[:, self.n_basis:]

    def log_amplitude(self, params: torch.Tensor) -> torch.Tensor:
        p = (torch.log(params) - self.p_mean) / self.p_std
        return self.a_mean + self.a_std * self._amp(p)

    def basis_cached(self, key, pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The trunk basis at pts, cached under `key` (the caller's name for that point set, e.g. a grid).

        The trunk does not depend on the parameters, so inference for a new parameter value on a known
        grid is the branch and amplitude nets plus one matrix product. The cache is only used without
        autograd and is invalidated when any trunk weight changes (in-place version counters)."""
        if torch.is_grad_enabled() or self.training:
            return self.basis(pts)
        versions = tuple(p._version for p in self.trunk.parameters())
        cache = self._basis_cache
        hit = cache.get(key)
        if hit is not None and hit[0] == versions and hit[1].dtype == pts.dtype and hit[1].device == pts.device:
            return hit[1], hit[2]
        tw, tv = self.basis(pts)
        if len(cache) >= 32:
            cache.pop(next(iter(cache)))
        cache[key] = (versions, tw, tv)
        return tw, tv

    def clear_basis_cache(self) -> None:
        self._basis_cache.clear()

    def shape_std(self, params: torch.Tensor, pts: torch.Tensor, basis=None) -> tuple[torch.Tensor, torch.Tensor]:
        """Standardized log amplitude (B,) and standardized shapes (B, P, 2) at points pts (P, 2);
        basis: the trunk basis (tw, tv) at pts if already known (basis_cached)."""
        a, bw, bv = self.encode(params)
        tw, tv = self.basis(pts) if basis is None else basis
        sw = bw @ tw.T + (self.beta[0] * pts[:, 1] if self.hard_s0 else self.beta[0])
        sv = bv @ tv.T + self.beta[1]
        return a, torch.stack([sw, sv], dim=-1)

    def forward(self, params: torch.Tensor, pts: torch.Tensor, basis=None) -> torch.Tensor:
        """Kernels (B, P, 2) = (Kw, Kv) in 1/m at the points pts = (x/L, s/L) (P, 2) for params (B, 3)."""
        a, s = self.shape_std(params, pts, basis)
        amp = torch.exp(self.a_mean + self.a_std * a)
        return amp[:, None, None] * self.untransform(self.y_mean + self.y_std * s)

    def shape(self, params: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        """Physical shapes S = K / A (B, P, 2)."""
        return self.untransform(self.y_mean + self.y_std * self.shape_std(params, pts)[1])

    def shape_with_grads(self, params: torch.Tensor, pts: torch.Tensor):
        """Physical shapes S (B, P, 2), their derivatives in x/L and s/L, and the log amplitude (B,).

        Derivatives of the trunk basis by forward-mode automatic differentiation (torch.func.jvp)."""
        a, bw, bv = self.encode(params)
        if self.hard_s0:  # derivatives of the effective basis (s/L) t_w, t_v in (x/L, s/L)
            t, dt_x = torch.func.jvp(self._basis_all, (pts,), (torch.tensor([1.0, 0.0]).to(pts).expand_as(pts),))
            _, dt_s = torch.func.jvp(self._basis_all, (pts,), (torch.tensor([0.0, 1.0]).to(pts).expand_as(pts),))
        else:
            t, dt_x = torch.func.jvp(self.trunk, (2.0 * pts - 1.0,), (torch.tensor([2.0, 0.0]).to(pts).expand_as(pts),))
            _, dt_s = torch.func.jvp(self.trunk, (2.0 * pts - 1.0,), (torch.tensor([0.0, 2.0]).to(pts).expand_as(pts),))
        K = self.n_basis
        sig = pts[:, 1]

        def combine(tt, bias):
            sw = bw @ tt[:, :K].T + bias[0]
            sv = bv @ tt[:, K:].T + bias[1]
            return torch.stack([sw, sv], dim=-1)

        zero = torch.zeros(2, dtype=pts.dtype, device=pts.device)
        if self.hard_s0:  # beta_w enters as beta_w s/L: d/d(s/L) = beta_w
            G = self.y_mean + self.y_std * combine(t, (self.beta[0] * sig, self.beta[1]))
            G_x = self.y_std * combine(dt_x, zero)
            G_s = self.y_std * combine(dt_s, (self.beta[0], zero[1]))
        else:
            G = self.y_mean + self.y_std * combine(t, self.beta)
            G_x = self.y_std * combine(dt_x, zero)
            G_s = self.y_std * combine(dt_s, zero)
        S = self.untransform(G)
        if self.target == "log":
            return S, S * G_x, S * G_s, self.a_mean + self.a_std * a
        return S, G_x, G_s, self.a_mean + self.a_std * a


class KernelPINN(nn.Module):
    """PINN for one parameter value: (x/L, s/L) -> (Kw, Kv) = exp(mu_a) (mu_c + sd_c net_c)."""

    kind = "kernel-pinn"

    def __init__(self, width: int = 64, depth: int = 4, activation: str = "tanh"):
        super().__init__()
        self.config = dict(width=width, depth=depth, activation=activation)
        self.net = mlp(2, 2, width, depth, activation)
        self.register_buffer("params", torch.zeros(3))
        self.register_buffer("a_mean", torch.zeros(()))
        self.register_buffer("y_mean", torch.zeros(2))
        self.register_buffer("y_std", torch.ones(2))

    def normalization(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("params", "a_mean", "y_mean", "y_std")}

    def shape(self, pts: torch.Tensor) -> torch.Tensor:
        return self.y_mean + self.y_std * self.net(2.0 * pts - 1.0)

    def forward(self, params: torch.Tensor | None, pts: torch.Tensor) -> torch.Tensor:
        """Kernels (B, P, 2); params are ignored except for their count: a PINN knows one parameter value."""
        B = 1 if params is None else params.shape[0]
        k = torch.exp(self.a_mean) * self.shape(pts)
        return k[None].expand(B, -1, -1)

    def shape_with_grads(self, params, pts):
        f = self.shape
        S, S_x = torch.func.jvp(f, (pts,), (torch.tensor([1.0, 0.0]).to(pts).expand_as(pts),))
        _, S_s = torch.func.jvp(f, (pts,), (torch.tensor([0.0, 1.0]).to(pts).expand_as(pts),))
        B = params.shape[0]
        return (S[None].expand(B, -1, -1), S_x[None].expand(B, -1, -1), S_s[None].expand(B, -1, -1),
                self.a_mean.expand(B))


class SequenceDeepONet(nn.Module):
    """The paper's NO-control law: lambda2 -> U(t_k) (open-loop sequence for one initial condition).

    branch(standardized lambda2) . trunk(2 t/T - 1) + bias, output in units of the training std of U."""

    kind = "sequence-deeponet"

    def __init__(self, n_basis: int = 32, width: int = 64, depth: int = 3, activation: str = "tanh",
                 T: float = 300.0):
        super().__init__()
        self.config = dict(n_basis=n_basis, width=width, depth=depth, activation=activation, T=T)
        self.T = T
        self.branch = mlp(1, n_basis, width, depth, activation)
        self.trunk = mlp(1, n_basis, width, depth, activation)
        self.bias = nn.Parameter(torch.zeros(()))
        for nm in ("l_mean", "u_mean"):
            self.register_buffer(nm, torch.zeros(()))
        for nm in ("l_std", "u_std"):
            self.register_buffer(nm, torch.ones(()))

    def normalization(self) -> dict:
        return {k: float(getattr(self, k)) for k in ("l_mean", "l_std", "u_mean", "u_std")}

    def forward(self, lambda2: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """U (B, P) in veh/s at times t (P,) s for lambda2 (B,) m/s."""
        b = self.branch(((lambda2 - self.l_mean) / self.l_std)[:, None])
        tr = self.trunk((2.0 * t / self.T - 1.0)[:, None])
        return self.u_mean + self.u_std * (b @ tr.T + self.bias)


class FeedbackOperator(nn.Module):
    """State-feedback NO-control law: (parameters, w(., t), z(., t) on n_sensors points) -> U(t).

    U = (branch(p~) . (w~, z~)) / n + mlp([p~, w~, z~]) correction... kept linear-plus-MLP:
    a branch net on the standardized log-parameters gives 2 n_sensors gains (a learned, state-linear
    law: backstepping is linear in the state) and a small MLP on (p~, w~, z~) adds a nonlinear term.
    Inputs w, z are divided by their training std; the output is in units of the training std of U."""

    kind = "feedback-operator"

    def __init__(self, n_sensors: int = 50, width: int = 128, depth: int = 3, activation: str = "tanh",
                 nonlinear: bool = True):
        super().__init__()
        self.config = dict(n_sensors=n_sensors, width=width, depth=depth, activation=activation,
                           nonlinear=nonlinear)
        self.n_sensors = n_sensors
        self.branch = mlp(3, 2 * n_sensors, width, depth, activation)
        self.corr = mlp(3 + 2 * n_sensors, 1, width, 2, activation) if nonlinear else None
        for nm, shape in (("p_mean", (3,)), ("f_mean", (2,))):
            self.register_buffer(nm, torch.zeros(shape))
        for nm, shape in (("p_std", (3,)), ("f_std", (2,)), ("u_std", ())):
            self.register_buffer(nm, torch.ones(shape))

    def normalization(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("p_mean", "p_std", "f_std", "u_std")}

    def forward(self, params: torch.Tensor, w: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """U (B,) veh/s from params (B, 3) and Riemann fields w, z (B, n_sensors) at x_i = (i + 1/2) L/n."""
        p = (torch.log(params) - self.p_mean) / self.p_std
        f = torch.cat([w / self.f_std[0], z / self.f_std[1]], dim=1)
        u = (self.branch(p) * f).sum(1) / math.sqrt(f.shape[1])
        if self.corr is not None:
            u = u + self.corr(torch.cat([p, f], dim=1))[:, 0]
        return self.u_std * u


NETWORKS = {cls.kind: cls for cls in (KernelDeepONet, KernelPINN, SequenceDeepONet, FeedbackOperator)}
