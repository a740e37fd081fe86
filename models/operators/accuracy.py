"""Worst-case accuracy of a kernel operator over its whole box, and the error map a checkpoint carries.

Points: a tensor grid of n points per axis, geometric spacing in each coordinate (tau on a log scale,
the characteristic speeds too: the kernels are steepest at the low corner), faces and corners
included, plus any held-out set (the Latin hypercube box-test). Error of one point: max abs error of
Kw and Kv over the (N+1)(N+2)/2 triangle nodes of the grid x_i = i L/N against the numerical solver,
divided by that point's max|K|; and, at the measurement grids the controllers use, the error of the
outlet gains Kw(L, s), Kv(L, s) at the cell centres s = (i + 1/2) L / nx against the closed form of the
uniform case (the exact solution; the solver agrees with it to 1e-15).

The error map (tensor-grid errors, max over N and the outlet grids) is stored in the checkpoint; at
run time `interpolate_error` gives the error at a design point by trilinear interpolation in the
log-coordinates (numpy only).
"""

from __future__ import annotations

import numpy as np

from .box import PARAM_NAMES, ParameterBox
from .datasets import kernel_sample

ERROR_MAP_VERSION = 1


def grid_axes(box: ParameterBox, n: int = 9) -> list[np.ndarray]:
    """Per coordinate, n geometrically spaced values from lo to hi (both included)."""
    if n < 2:
        raise ValueError(f"points per axis must be >= 2, got {n}")
    return [np.geomspace(lo, hi, n) for lo, hi in zip(box.lo, box.hi)]


def tensor_grid(box: ParameterBox, n: int = 9) -> np.ndarray:
    """(n^3, 3) points of the tensor grid, lambda1 slowest, tau fastest (C order of (n, n, n))."""
    a = grid_axes(box, n)
    return np.stack([g.ravel() for g in np.meshgrid(*a, indexing="ij")], 1)


def point_errors(net, params: np.ndarray, L: float, Ns=(100,), outlet_nx=(100,), exact=None,
                 device: str = "cpu") -> dict:
    """Per point errors (relative to max|K|): 'triangle_N<N>' for each N, 'outlet_nx<nx>' for each nx,
    and 'max' over all of them. exact: optional {N: (Kw, Kv)} precomputed solver kernels (n, M)."""
    import torch  # lazy: torch (1.5 s import) only for a network's errors; the error maps need numpy only  # noqa: PLC0415

    from .training import predict_kernels  # lazy: the training module imports torch at its top  # noqa: PLC0415

    params = np.atleast_2d(np.asarray(params, dtype=float))
    out = {}
    for N in Ns:
        if exact is not None and N in exact:
            Kw, Kv = exact[N]
        else:
            ks = [kernel_sample(*p, L, N) for p in params]
            Kw, Kv = np.stack([k[0] for k in ks]), np.stack([k[1] for k in ks])
        pw, pv = predict_kernels(net, params, N, device)
        kmax = np.maximum(np.abs(Kw).max(1), np.abs(Kv).max(1))
        out[f"triangle_N{N}"] = np.maximum(np.abs(pw - Kw).max(1), np.abs(pv - Kv).max(1)) / kmax
    l1, l2, tau = params[:, 0:1], params[:, 1:2], params[:, 2:3]
    k0 = 1.0 / (tau * (l1 + l2))
    for nx in outlet_nx:
        s = (np.arange(nx) + 0.5) * L / nx
        pts = torch.as_tensor(np.stack([np.ones_like(s), s / L], 1), dtype=torch.float64, device=device)
        with torch.no_grad():
            k = np.concatenate([net(torch.as_tensor(params[c:c + 256], dtype=torch.float64, device=device),
                                    pts).cpu().numpy() for c in range(0, len(params), 256)])
        ew = np.abs(k[..., 0] - k0 * np.exp(-s[None] / (tau * l1))).max(1)
        ev = np.abs(k[..., 1] + k0).max(1)
        out[f"outlet_nx{nx}"] = np.maximum(ew, ev) / k0[:, 0]
    out["max"] = np.max(np.stack(list(out.values())), 0)
    return out


def summarize(err: np.ndarray, params: np.ndarray) -> dict:
    i = int(np.argmax(err))
    return {"n": int(len(err)), "max": float(err.max()), "p95": float(np.quantile(err, 0.95)),
            "median": float(np.median(err)), "argmax": dict(zip(PARAM_NAMES, map(float, params[i])))}


def worst_case(net, box: ParameterBox, n_axis: int = 9, Ns=(100,), outlet_nx=(100,), held_out=None,
               device: str = "cpu") -> tuple[dict, dict]:
    """Worst case over the tensor grid (+ held_out: a KernelDataset at its own N, e.g. box-test).

    Returns (summary, error_map): summary = {max, p95, median, argmax, n, per_set: {...}} and the
    error map {version, axes, errors (n, n, n): max over the N and outlet grids, ...} for the checkpoint."""
    P = tensor_grid(box, n_axis)
    e = point_errors(net, P, box.L, Ns, outlet_nx, device=device)
    parts = {"tensor_grid": summarize(e["max"], P)}
    for k, v in e.items():
        if k != "max":
            parts[f"tensor_grid_{k}"] = summarize(v, P)
    allp, alle = [P], [e["max"]]
    if held_out is not None:
        eh = point_errors(net, held_out.params, held_out.L, (held_out.N,), outlet_nx,
                          exact={held_out.N: (held_out.Kw, held_out.Kv)}, device=device)
        parts["held_out"] = summarize(eh["max"], held_out.params)
        allp.append(held_out.params)
        alle.append(eh["max"])
    allp, alle = np.concatenate(allp), np.concatenate(alle)
    summary = dict(summarize(alle, allp), per_set=parts, Ns=list(Ns), outlet_nx=list(outlet_nx), n_axis=n_axis)
    emap = {"version": ERROR_MAP_VERSION, "params": list(PARAM_NAMES), "spacing": "geometric",
            "axes": [a.tolist() for a in grid_axes(box, n_axis)],
            "errors": e["max"].reshape(n_axis, n_axis, n_axis).tolist(), "Ns": list(Ns),
            "outlet_nx": list(outlet_nx),
            "measure": "max abs error of Kw, Kv / max|K| (triangle nodes vs the solver, outlet cell centres "
                       "vs the closed form)"}
    return summary, emap


def interpolate_error(emap: dict, lambda1: float, lambda2: float, tau: float) -> float:
    """Error of the operator at a point inside the map's box: trilinear interpolation of the map in the
    log-coordinates (the map's axes are geometric), clamped to the box."""
    if emap.get("version") != ERROR_MAP_VERSION:
        raise ValueError(f"error map version {emap.get('version')!r}, this code reads {ERROR_MAP_VERSION}")
    E = np.asarray(emap["errors"], dtype=float)
    idx, wts = [], []
    for ax, v in zip(emap["axes"], (lambda1, lambda2, tau)):
        la = np.log(np.asarray(ax, dtype=float))
        lv = float(np.clip(np.log(v), la[0], la[-1]))
        k = int(np.clip(np.searchsorted(la, lv) - 1, 0, len(la) - 2))
        t = (lv - la[k]) / (la[k + 1] - la[k])
        idx.append(k)
        wts.append(t)
    out = 0.0
    for c in range(8):
        b = [(c >> d) & 1 for d in range(3)]
        w = np.prod([wts[d] if b[d] else 1.0 - wts[d] for d in range(3)])
        out += w * E[idx[0] + b[0], idx[1] + b[1], idx[2] + b[2]]
    return float(out)
