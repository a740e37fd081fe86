"""Plots of a calibration result (PNG): fitted fundamental diagram, space-time fields of the data.

Both work from the result dict (CalibrationResult.to_dict() or the saved JSON), so a stored
calibration can be re-plotted. matplotlib is used through its object API (no pyplot state, no
backend switch).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy import stats

from calibration.fit import three_parameter_flow
from models.fd import fd_from_dict

__all__ = ["plot_fd", "plot_fields", "plot_all"]


def _figure(w: float, h: float):
    from matplotlib.figure import Figure  # lazy: matplotlib (0.4 s import) only when a plot is drawn  # noqa: PLC0415

    return Figure(figsize=(w, h), constrained_layout=True)


def _arr(v) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in np.ravel(np.array(v, dtype=object))],
                    dtype=float).reshape(np.shape(np.array(v, dtype=object)))


def _points(d: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(density veh/m, flow veh/s, used mask) of the data points of a result dict."""
    data = d["data"]
    if data.get("cells"):
        c = data["cells"]
        k, q = _arr(c["density"]).ravel(), _arr(c["flow"]).ravel()
        used = np.array(c["used"], dtype=bool).ravel() if c.get("used") is not None else \
            np.ones(k.size, bool)
        return k, q, used
    p = data["points"]
    k, q = _arr(p["density"]), _arr(p["flow"])
    return k, q, np.ones(k.size, bool)


def _band(d: dict, rho: np.ndarray, level_t: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Delta-method confidence band of the fitted Q(rho) from the stored covariance."""
    cov = np.array(d["fit"].get("cov", np.full((3, 3), np.nan)), dtype=float)
    if not np.all(np.isfinite(cov)):
        return None
    fd = d["fd"]
    th = np.array([fd["zeta"], fd["kappa"], fd["p"]])
    G = np.zeros((rho.size, 3))
    for i in range(3):
        h = 1e-6 * max(abs(th[i]), 1e-8)
        tp, tm = th.copy(), th.copy()
        tp[i] += h
        tm[i] -= h
        G[:, i] = (three_parameter_flow(rho, *tp, fd["rho_m"])
                   - three_parameter_flow(rho, *tm, fd["rho_m"])) / (2 * h)
    se = np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", G, cov, G), 0.0))
    q = three_parameter_flow(rho, *th, fd["rho_m"])
    return q - level_t * se, q + level_t * se


def plot_fd(d: dict, path, *, reference: dict | None = None) -> Path:
    """Flow-density and speed-density scatter of the cells with the fitted curves.

    reference: optional FD dict (models.fd to_dict form) drawn for comparison (e.g. the paper's).
    """
    fd = fd_from_dict(d["fd"])
    k, q, used = _points(d)
    fig = _figure(12, 4.6)
    ax1, ax2 = fig.subplots(1, 2)
    kmax = max(float(np.nanmax(k)) * 1.15, fd.rho_c * 1.3)
    kmax = min(kmax, fd.rho_m)
    rho = np.linspace(1e-6, kmax, 400)
    fit = d["fit"]
    ok = used & np.isfinite(k) & np.isfinite(q)
    for ax, y, yl, conv in ((ax1, q, "flow (veh/h)", 3600.0), (ax2, None, "speed (km/h)", 3.6)):
        if y is None:
            pos = ok & (k > 0)
            ax.scatter(k[pos] * 1e3, q[pos] / k[pos] * 3.6, s=9, alpha=0.55, color="tab:blue",
                       label=f"Edie cells (n={int(pos.sum())})")
            ax.plot(rho * 1e3, fd.V(rho) * 3.6, color="tab:red", lw=2, label="three-parameter fit")
        else:
            ax.scatter(k[ok] * 1e3, y[ok] * conv, s=9, alpha=0.55, color="tab:blue",
                       label=f"cells used (n={int(ok.sum())})")
            if (~used).any():
                nu = ~used & np.isfinite(k) & np.isfinite(q)
                ax.scatter(k[nu] * 1e3, y[nu] * conv, s=9, color="0.7", label="cells not used")
            band = _band(d, rho, float(stats.t.ppf(0.5 + fit.get("ci_level", 0.95) / 2,
                                                    max(fit["n_points"] - 3, 1))))
            if band is not None:
                ax.fill_between(rho * 1e3, band[0] * conv, band[1] * conv, color="tab:red",
                                alpha=0.15, lw=0, label=f"{fit.get('ci_level', 0.95):.0%} band")
            ax.plot(rho * 1e3, fd.Q(rho) * conv, color="tab:red", lw=2,
                    label=(f"three-parameter: zeta={fd.zeta * 3600:.0f} veh/h, "
                           f"kappa={fd.kappa:.3g}, p={fd.p:.3f}\nRMSE {fit['rmse_veh_h']:.0f} "
                           f"veh/h, R2 {fit['r2']:.3f}"))
        gs = fit.get("greenshields")
        if gs:
            g = fd_from_dict(gs["fd"])
            rr = rho[rho < g.rho_m]
            yy = g.Q(rr) * conv if y is not None else g.V(rr) * conv
            ax.plot(rr * 1e3, yy, "--", color="tab:green",
                    label=f"Greenshields (v_f {g.v_f * 3.6:.0f} km/h, rho_m {g.rho_m * 1e3:.0f}"
                          f" veh/km, R2 {gs['r2']:.3f})" if y is not None else "Greenshields")
        if reference:
            r = fd_from_dict(reference)
            yy = r.Q(rho) * conv if y is not None else r.V(rho) * conv
            ax.plot(rho * 1e3, yy, ":", color="k", lw=1.8, label=reference.get("label",
                                                                                 "reference"))
        ax.axvline(fd.rho_c * 1e3, color="tab:red", lw=0.8, ls="-.")
        eq = d.get("equilibrium")
        if eq:
            yv = eq["q_star"] * conv if y is not None else eq["v_star"] * conv
            ax.plot([eq["rho_star"] * 1e3], [yv], "k*", ms=12,
                    label=f"rho* = {eq['rho_star'] * 1e3:.0f} veh/km")
        ax.set_xlabel("density (veh/km, all lanes)")
        ax.set_ylabel(yl + (", all lanes" if y is not None else ""))
        ax.set_xlim(0, kmax * 1e3)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    src = Path(d["data"].get("source", "")).name
    fig.suptitle(f"Fundamental diagram calibration: {src}  (rho_m = {fd.rho_m * 1e3:.0f} veh/km, "
                 f"rho_c = {fd.rho_c * 1e3:.0f} veh/km)", fontsize=10)
    return _save(fig, path)


def plot_fields(d: dict, path) -> Path | None:
    """Space-time density and speed fields of the data window (time across, space up).

    Trajectory calibrations have their Edie cells; aggregated tables are drawn when their x and t
    columns form a grid. Returns None when there is nothing to draw.
    """
    data = d["data"]
    if data.get("cells"):
        c = data["cells"]
        te, xe = np.array(c["t_edges"]), np.array(c["x_edges"])
        dens, spd = _arr(c["density"]), _arr(c["speed"])
    elif data.get("points") and "x" in data["points"] and "t" in data["points"]:
        p = data["points"]
        x, t = _arr(p["x"]), _arr(p["t"])
        xs, ts = np.unique(x), np.unique(t)
        if xs.size * ts.size != x.size or xs.size < 2 or ts.size < 2:
            return None
        ix, it = np.searchsorted(xs, x), np.searchsorted(ts, t)
        dens = np.full((ts.size, xs.size), np.nan)
        dens[it, ix] = _arr(p["density"])
        spd = np.full_like(dens, np.nan)
        if "speed" in p:
            spd[it, ix] = _arr(p["speed"])
        else:
            spd[it, ix] = np.divide(_arr(p["flow"]), _arr(p["density"]))
        xe = np.concatenate([[xs[0] - (xs[1] - xs[0]) / 2], (xs[1:] + xs[:-1]) / 2,
                             [xs[-1] + (xs[-1] - xs[-2]) / 2]])
        te = np.concatenate([[ts[0] - (ts[1] - ts[0]) / 2], (ts[1:] + ts[:-1]) / 2,
                             [ts[-1] + (ts[-1] - ts[-2]) / 2]])
    else:
        return None
    fig = _figure(12, 4.2)
    axes = fig.subplots(1, 2)
    for ax, z, label, cmap in ((axes[0], dens * 1e3, "density (veh/km, all lanes)", "viridis_r"),
                               (axes[1], spd * 3.6, "speed (km/h)", "RdYlGn")):
        m = ax.pcolormesh(te, xe, np.ma.masked_invalid(z).T, cmap=cmap, shading="flat")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("x (m)")
        fig.colorbar(m, ax=ax, label=label)
    w = data.get("window", {})
    fig.suptitle(f"Edie fields, {Path(data.get('source', '')).name}: dx = {data.get('dx', '-')} m, "
                 f"dt = {data.get('dt', '-')} s, window x [{w.get('x0')}, {w.get('x1')}] m, "
                 f"t [{w.get('t0')}, {w.get('t1')}] s", fontsize=10)
    return _save(fig, path)


def plot_all(d: dict, out_dir, *, reference: dict | None = None) -> list[Path]:
    """fd_fit.png and fields.png in out_dir; returns the files written."""
    out = Path(out_dir)
    files = [plot_fd(d, out / "fd_fit.png", reference=reference)]
    f = plot_fields(d, out / "fields.png")
    if f is not None:
        files.append(f)
    return files


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path
