"""Controllers built on neural operators (torch imported here; the core does not import this module).

- kernel_controller: NO-, PINO- or PINN-kernels plugged into the backstepping law
  (models.control.Backstepping with the operator's Kernels).
- PaperSequenceController: the paper's NO-control law, lambda2 -> open-loop sequence U(t_k) for the
  nominal stop-and-go initial condition (no state input; for reproduction only).
- FeedbackOperatorController: a state-feedback operator (parameters, w(., t), z(., t)) -> q_out(t).

Every operator has a training box; a design model outside it is refused with OutOfBoxError, or, with
fallback=True (or "exact"), served by exact backstepping (numerical kernels) with a warning.
A kernel operator whose checkpoint carries a measured error map (models.operators.accuracy) also knows
its accuracy at the design point: if the interpolated error exceeds `tol` (default 1e-3 of max|K|),
building the controller warns (OperatorAccuracyWarning), or, with fallback=True / "exact", uses exact
kernels instead.
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch

from ..control import Backstepping
from ..fd import DesignModel
from ..kernels import Kernels
from ..measurement import Measurement
from ..riemann import RiemannCoordinates
from .accuracy import interpolate_error
from .box import OutOfBoxError, ParameterBox
from .checkpoint import load_checkpoint
from .shipped import SHIPPED, shipped_path
from .datasets import paper_lambda1, triangle_nodes

DEFAULT_TOL = 1e-3  # max abs kernel error / max|K| accepted without a warning


class OperatorAccuracyWarning(UserWarning):
    """A kernel operator's measured error at the design point exceeds the tolerance."""




@lru_cache(maxsize=16)
def _load(path: str, device: str = "cpu"):
    return load_checkpoint(path, device=device)


# the network kind each operator controller runs (a checkpoint of another kind is refused under its name)
NETWORK_KIND = {"no-kernels": "kernel-deeponet", "pino-kernels": "kernel-deeponet", "pinn-kernels": "kernel-pinn",
                "no-control-paper": "sequence-deeponet", "no-control-feedback": "feedback-operator"}


def load_operator(name_or_path: str | Path, device: str = "cpu", expect: str | None = None):
    """(network, checkpoint info) of a shipped operator name (see SHIPPED) or a checkpoint path.
    expect: the operator controller the weights are for; a checkpoint of another network kind is refused."""
    p = Path(name_or_path)
    if str(name_or_path) in SHIPPED:
        expect = expect or str(name_or_path)
        p = shipped_path(str(name_or_path))
        if not p.exists():
            raise FileNotFoundError(f"shipped weights {p} are missing; train them with `cosim train {name_or_path}`")
    net, info = _load(str(p), str(device))
    want = NETWORK_KIND.get(expect or "")
    if want is not None and info.get("kind") != want:
        made = (info.get("meta") or {}).get("name")
        raise ValueError(f"{p}: a {info.get('kind')} checkpoint{f' ({made})' if made else ''}, not weights for "
                         f"{expect} (which runs a {want} network)")
    return net, info


@lru_cache(maxsize=8)
def _triangle(N: int, device: str):
    """Indices (i, j), j <= i, of the (N+1) x (N+1) grid and the points (i/N, j/N) as a tensor."""
    i, j, x, s = triangle_nodes(N)
    return i, j, torch.as_tensor(np.stack([x, s], 1), dtype=torch.float64, device=device)


def model_params(model: DesignModel) -> tuple[float, float, float]:
    return float(model.lambda1), float(model.lambda2), float(model.tau)


def at_training_length(model: DesignModel, L0: float) -> tuple[tuple[float, float, float], float]:
    """((lambda1, lambda2, tau L0 / L), a = L0 / L): a road of length L served at an operator's length L0.

    Scale invariance: with x -> a x, s -> a s, t -> a t, tau -> a tau (speeds fixed), c scales by 1/a and
    K(a x, a s; a tau, a L) = K(x, s; tau, L) / a, while the Riemann fields at relative positions and the
    backstepping law (integrals of 1/m kernels over m) are unchanged (exact, tested)."""
    l1, l2, tau = model_params(model)
    a = float(L0) / float(model.L)
    return (l1, l2, tau * a), a


class KernelOperator:
    """A trained kernel operator (DeepONet or PINN) with its training box."""

    def __init__(self, net, info: dict, device: str = "cpu"):
        self.net, self.info, self.device = net, info, device
        self.box = ParameterBox.from_dict(info["box"])
        self.kind = info["kind"]
        self.error_map = info.get("error_map") or None

    def error_at(self, lambda1: float, lambda2: float, tau: float) -> float | None:
        """Measured error (max abs error / max|K|) interpolated from the checkpoint's error map at a point
        of the box (at the training length); None if the checkpoint carries no map."""
        if self.error_map is None:
            return None
        return interpolate_error(self.error_map, lambda1, lambda2, tau)

    @classmethod
    def load(cls, name_or_path: str | Path, device: str = "cpu", expect: str | None = None) -> "KernelOperator":
        net, info = load_operator(name_or_path, device, expect)
        return cls(net, info, device)

    def check(self, lambda1: float, lambda2: float, tau: float, L: float) -> None:
        if self.kind == "kernel-pinn":
            p = self.info["normalization"]["params"]
            if not np.allclose([lambda1, lambda2, tau], p, rtol=1e-6) or abs(L - self.box.L) > 1e-9 * L:
                raise OutOfBoxError(
                    f"the PINN was fitted for lambda1={p[0]:.6g}, lambda2={p[1]:.6g}, tau={p[2]:.6g}, "
                    f"L={self.box.L:.6g} only; got lambda1={lambda1:.6g}, lambda2={lambda2:.6g}, tau={tau:.6g}, "
                    f"L={L:.6g}. Use exact kernels (cosim pde --operator-fallback exact; Python: fallback=True).")
            return
        self.box.check(lambda1, lambda2, tau, L, what=f"operator ({self.kind})")

    @torch.no_grad()
    def outlet(self, lambda1: float, lambda2: float, tau: float, s: np.ndarray, L: float | None = None,
               check: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Kw(L, s), Kv(L, s) (1/m) at any points s (m): discretization-free."""
        L = self.box.L if L is None else L
        if check:
            self.check(lambda1, lambda2, tau, L)
        s = np.asarray(s, dtype=float)
        pts = torch.as_tensor(np.stack([np.ones_like(s), s / L], 1), dtype=torch.float64, device=self.device)
        k = self._infer(lambda1, lambda2, tau, pts, ("outlet", float(L), s.tobytes()))
        return k[:, 0], k[:, 1]

    def _infer(self, lambda1: float, lambda2: float, tau: float, pts: torch.Tensor, key) -> np.ndarray:
        """Kernels (P, 2) at pts for one parameter value; a DeepONet reuses its cached trunk basis."""
        p = torch.tensor([[lambda1, lambda2, tau]], dtype=torch.float64, device=self.device)
        if hasattr(self.net, "basis_cached"):
            k = self.net(p, pts, basis=self.net.basis_cached(key, pts))[0]
        else:
            k = self.net(p, pts)[0]
        return k.cpu().numpy()

    @torch.no_grad()
    def kernels(self, lambda1: float, lambda2: float, tau: float, N: int = 100, L: float | None = None,
                check: bool = True) -> Kernels:
        """Kernels on the (N+1) x (N+1) grid x_i = i L/N (NaN above the diagonal), any N."""
        L = self.box.L if L is None else L
        if check:
            self.check(lambda1, lambda2, tau, L)
        i, j, pts = _triangle(int(N), str(self.device))
        k = self._infer(lambda1, lambda2, tau, pts, ("triangle", int(N)))
        Kw = np.full((N + 1, N + 1), np.nan)
        Kv = np.full((N + 1, N + 1), np.nan)
        Kw[i, j], Kv[i, j] = k[:, 0], k[:, 1]
        return Kernels(float(L), Kw, Kv)

    def for_model(self, model: DesignModel, N: int = 100) -> Kernels:
        return self.kernels(*model_params(model), N=N, L=model.L)


class OperatorAccuracyError(ValueError):
    """The operator's measured error at the design point exceeds the tolerance (internal: fallback)."""


class OperatorOutlet:
    """Outlet kernels Kw(L, s), Kv(L, s) evaluated by the operator at whatever points the controller asks
    (the measurement cell centres): what models.control.Backstepping needs of a Kernels object.

    expected_error: the operator's measured error at the design point (error map; None without one)."""

    def __init__(self, op: KernelOperator, model: DesignModel, tol: float | None = DEFAULT_TOL,
                 strict: bool = False):
        # served at the operator's length L0 (at_training_length), the kernels scaled by L0 / L
        self.op, self.L0 = op, float(op.box.L)
        self._p, self.scale = at_training_length(model, self.L0)
        op.check(*self._p, self.L0)
        self.expected_error = op.error_at(*self._p)
        if tol is not None and self.expected_error is not None and self.expected_error > tol:
            msg = (f"the operator's measured kernel error at lambda1={self._p[0]:.4g}, lambda2={self._p[1]:.4g}, "
                   f"tau={self._p[2]:.4g} s (L = {self.L0:g} m) is {self.expected_error:.2e} of max|K|, above the "
                   f"tolerance {tol:.2e}")
            if strict:
                raise OperatorAccuracyError(msg)
            warnings.warn(msg + " (use fallback='exact' for exact kernels)", OperatorAccuracyWarning, stacklevel=3)

    def at_outlet(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        kw, kv = self.op.outlet(*self._p, np.asarray(s, dtype=float) * self.scale, L=self.L0, check=False)
        return kw * self.scale, kv * self.scale


def _fallback(name: str, model: DesignModel, err: Exception, N: int) -> Backstepping:
    warnings.warn(f"{name}: {err} -> falling back to exact backstepping (numerical kernels)", stacklevel=3)
    return Backstepping(model, "numerical", N=N, name=f"{name}(fallback)")


def _fallback_mode(fallback) -> bool:
    if fallback in (False, None, "none"):
        return False
    if fallback in (True, "exact"):
        return True
    raise ValueError(f"fallback must be False/'none' or True/'exact', got {fallback!r}")


def kernel_controller(name: str, model: DesignModel, operator: str | Path | KernelOperator | None = None,
                      fallback: bool | str = False, N: int = 200, device: str = "cpu",
                      tol: float | None = DEFAULT_TOL) -> Backstepping:
    """Backstepping with operator kernels: the operator gives Kw(L, s), Kv(L, s) directly at the
    measurement cell centres (discretization-free), once per measurement grid. N: grid of the exact
    fallback solver. tol: accepted measured error (max abs error / max|K|) at the design point, from
    the checkpoint's error map (None: no check). fallback=True or "exact": outside the box or above tol,
    exact backstepping (numerical kernels) with a warning; False: out of box raises, above tol warns."""
    exact = _fallback_mode(fallback)
    if tol is not None and not (tol > 0):
        raise ValueError(f"tol must be positive (or None), got {tol!r}")
    op = operator if isinstance(operator, KernelOperator) else KernelOperator.load(operator or name, device, expect=name)
    try:
        k = OperatorOutlet(op, model, tol=tol, strict=exact)
    except (OutOfBoxError, OperatorAccuracyError) as e:
        if not exact:
            raise
        return _fallback(name, model, e, N)
    return Backstepping(model, kernels=k, name=name)


class PaperSequenceController:
    """The paper's NO-control law: an open-loop sequence U(t) = q_out(t) - q* from lambda2 alone.

    Valid only on the paper's family (lambda1 = (v_f - lambda2)/2 with v_f = 40 m/s, tau = 60 s,
    L = 500 m) and for the stop-and-go initial condition it was trained on; it ignores the measurement."""

    def __init__(self, model: DesignModel, operator: str | Path = "no-control-paper", fallback: bool = False,
                 device: str = "cpu", name: str = "no-control-paper", ic: str = "stop-and-go",
                 amplitude: float | None = None):
        self.model, self.name = model, name
        self.net, self.info = load_operator(operator, device, expect=name)
        fam = self.info["meta"]["family"]
        lo, hi = fam["lambda2"]
        l1, l2, tau = model_params(model)
        problems = []
        if not (lo <= l2 <= hi):
            problems.append(f"lambda2 = {l2:.6g} outside [{lo:.6g}, {hi:.6g}]")
        if abs(l1 - paper_lambda1(l2, fam["v_f"])) > 1e-6 * l1:
            problems.append(f"lambda1 = {l1:.6g} is not (v_f - lambda2)/2 = {paper_lambda1(l2, fam['v_f']):.6g} "
                            f"(v_f = {fam['v_f']} m/s)")
        if abs(tau - fam["tau"]) > 1e-9 * tau or abs(model.L - fam["L"]) > 1e-9 * model.L:
            problems.append(f"tau = {tau:.6g} s, L = {model.L:.6g} m differ from the trained {fam['tau']} s, {fam['L']} m")
        if ic != fam["ic"] or amplitude not in (None, 0.1):
            problems.append(f"initial condition {ic!r} (amplitude {amplitude}) is not the trained {fam['ic']!r} "
                            "(amplitude 0.1): an open-loop sequence cannot react to another one")
        self._inner = None
        if problems:
            err = OutOfBoxError("no-control-paper is trained on the paper's lambda2 family only: " + "; ".join(problems)
                                + ". Use exact backstepping (cosim pde --operator-fallback exact; Python: fallback=True).")
            if not fallback:
                raise err
            self._inner = _fallback(name, model, err, 200)
            self.name = self._inner.name
            return
        self._T = float(fam["T"])
        with torch.no_grad():
            tg = torch.linspace(0.0, self._T, int(fam["n_t"]), dtype=torch.float64)
            self._tgrid = tg.numpy()
            self._U = self.net(torch.tensor([l2], dtype=torch.float64), tg)[0].numpy()

    def command(self, t: float, m: Measurement) -> float:
        if self._inner is not None:
            return self._inner.command(t, m)
        return self.model.eq.q_star + float(np.interp(t, self._tgrid, self._U, right=0.0))

    def reset(self) -> None:
        if self._inner is not None:
            self._inner.reset()


def riemann_fields(model: DesignModel, m: Measurement, n_sensors: int) -> tuple[np.ndarray, np.ndarray]:
    """w(x_i), z(x_i) at the sensor points x_i = (i + 1/2) L / n_sensors (linear interpolation of the
    measured q~, v~ on the measurement cells, constant beyond the first and last cell)."""
    eq = model.eq
    xs = (np.arange(n_sensors) + 0.5) * model.L / n_sensors
    qd = np.interp(xs, m.x, m.q - eq.q_star)
    vd = np.interp(xs, m.x, m.v - eq.v_star)
    return RiemannCoordinates.of(model).to_wz(qd, vd, xs)


class FeedbackOperatorController:
    """State-feedback NO-control law: q_out = q* + net(lambda1, lambda2, tau; w(., t), z(., t))."""

    def __init__(self, model: DesignModel, operator: str | Path = "no-control-feedback", fallback: bool = False,
                 device: str = "cpu", name: str = "no-control-feedback"):
        self.model, self.name, self.device = model, name, device
        self.net, self.info = load_operator(operator, device, expect=name)
        self.box = ParameterBox.from_dict(self.info["box"])
        self._inner = None
        p, _ = at_training_length(model, self.box.L)  # the law is unchanged by the scaling
        try:
            self.box.check(*p, what="feedback operator")
        except OutOfBoxError as e:
            if not fallback:
                raise
            self._inner = _fallback(name, model, e, 200)
            self.name = self._inner.name
        self._p = torch.tensor([p], dtype=torch.float64, device=device)
        self._n = int(self.info["config"]["n_sensors"])

    @torch.no_grad()
    def command(self, t: float, m: Measurement) -> float:
        if self._inner is not None:
            return self._inner.command(t, m)
        w, z = riemann_fields(self.model, m, self._n)
        u = self.net(self._p, torch.as_tensor(w[None], dtype=torch.float64, device=self.device),
                     torch.as_tensor(z[None], dtype=torch.float64, device=self.device))
        return self.model.eq.q_star + float(u[0])

    def reset(self) -> None:
        if self._inner is not None:
            self._inner.reset()
