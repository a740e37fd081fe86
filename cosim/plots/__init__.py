"""Plots of Results (PNG). The only place besides other cosim plot modules that imports matplotlib."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cosim.simulate import Result


def _plt():
    import matplotlib  # lazy: matplotlib (0.4 s import) only when a plot is drawn  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib (0.4 s import) only when a plot is drawn  # noqa: PLC0415

    return plt


def heatmaps(r: Result, path: str | Path) -> Path:
    """Space-time heat maps of density (veh/km) and speed (km/h)."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    ext = [r.x[0], r.x[-1], r.t[0], r.t[-1]]
    for ax, data, label, cmap in ((axes[0], r.rho * 1e3, "density (veh/km)", "viridis_r"),
                                  (axes[1], r.v * 3.6, "speed (km/h)", "RdYlGn")):
        im = ax.imshow(data, origin="lower", aspect="auto", extent=ext, cmap=cmap, interpolation="nearest")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("t (s)")
        fig.colorbar(im, ax=ax, label=label)
    fig.suptitle(f"{r.scenario['name']} - {r.controller} ({r.scenario['plant']} plant)")
    return _save(fig, path)


def surfaces(r: Result, path: str | Path, stride: int | None = None) -> Path:
    """3-D surfaces of density and speed."""
    plt = _plt()
    stride = stride or max(1, r.t.size // 150)
    X, T = np.meshgrid(r.x, r.t[::stride])
    fig = plt.figure(figsize=(11, 4.5), constrained_layout=True)
    for k, (data, label) in enumerate(((r.rho[::stride] * 1e3, "density (veh/km)"), (r.v[::stride] * 3.6, "speed (km/h)"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        ax.plot_surface(X, T, data, cmap="viridis", linewidth=0, antialiased=False)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("t (s)")
        ax.set_zlabel(label)
    fig.suptitle(f"{r.scenario['name']} - {r.controller} ({r.scenario['plant']} plant)")
    return _save(fig, path)


def comparison(results: list[Result], path: str | Path) -> Path:
    """q_out(t) and the relative state norm for several controllers."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for r in results:
        axes[0].plot(r.t[:-1], r.q_out * 3600, label=r.controller)
        axes[1].semilogy(r.t, np.maximum(r.rel_norm, 1e-16), label=r.controller)
    sc = results[0].scenario if results else {}
    q_star = (sc.get("model") or {}).get("equilibrium", {}).get("q_star")
    if q_star is not None:
        axes[0].axhline(q_star * 3600, color="black", lw=0.8, ls=":", label="q* (equilibrium)")
    axes[0].set_xlabel("t (s)")
    axes[0].set_ylabel("outflow q(L, t) (veh/h)")
    axes[0].legend()
    axes[1].set_xlabel("t (s)")
    axes[1].set_ylabel("relative L2 norm")
    axes[1].axhline(1e-2, color="grey", lw=0.8, ls="--", label="1e-2 (convergence)")
    axes[1].legend()
    if sc:
        fig.suptitle(f"{sc.get('name', '')}, {sc.get('plant', '')} plant")
    return _save(fig, path)


def comparison_fields(results: list[Result], path: str | Path) -> Path:
    """Density heat maps side by side, one per controller, same colour scale."""
    plt = _plt()
    n = len(results)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n + 1, 3.8), constrained_layout=True, squeeze=False)
    lo = min(float(r.rho.min()) for r in results) * 1e3
    hi = max(float(r.rho.max()) for r in results) * 1e3
    for ax, r in zip(axes[0], results):
        im = ax.imshow(r.rho * 1e3, origin="lower", aspect="auto", extent=[r.x[0], r.x[-1], r.t[0], r.t[-1]],
                       vmin=lo, vmax=hi, cmap="viridis_r")
        ax.set_title(r.controller)
        ax.set_xlabel("x (m)")
    axes[0][0].set_ylabel("t (s)")
    if results:
        fig.suptitle(f"{results[0].scenario.get('name', '')}, {results[0].scenario.get('plant', '')} plant: density")
    fig.colorbar(im, ax=axes[0].tolist(), label="density (veh/km)")
    return _save(fig, path)


def kernels_plot(Kw: np.ndarray, Kv: np.ndarray, L: float, path: str | Path, title: str = "") -> Path:
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, K, nm in ((axes[0], Kw, "Kw"), (axes[1], Kv, "Kv")):
        im = ax.imshow(K, origin="lower", extent=[0, L, 0, L], cmap="coolwarm")
        ax.set_xlabel("s (m)")
        ax.set_ylabel("x (m)")
        ax.set_title(nm + " (1/m)")
        fig.colorbar(im, ax=ax)
    fig.suptitle(title)
    return _save(fig, path)


def kernel_errors_plot(exact, kernels: dict, path: str | Path) -> Path:
    """|K - K_exact| / max|K_exact| on the triangle, one row per operator (kernels: name -> Kernels)."""
    plt = _plt()
    scale = exact.max_abs()
    fig, axes = plt.subplots(len(kernels), 2, figsize=(10, 3.6 * len(kernels)), constrained_layout=True,
                             squeeze=False)
    for row, (n, k) in zip(axes, kernels.items()):
        for ax, e, nm in ((row[0], k.Kw - exact.Kw, "Kw"), (row[1], k.Kv - exact.Kv, "Kv")):
            im = ax.imshow(np.abs(e) / scale, origin="lower", extent=[0, exact.L, 0, exact.L], cmap="magma")
            ax.set_title(f"{n}: |{nm} - exact| / max|K|")
            ax.set_xlabel("s (m)")
            ax.set_ylabel("x (m)")
            fig.colorbar(im, ax=ax)
    return _save(fig, path)


def error_map_slices(maps: dict, path: str | Path, tol: float | None = 1e-3) -> Path:
    """Kernel-operator error over the box: for each operator (maps: name -> error map of
    models.operators.accuracy) the error over (lambda1, lambda2) at the lowest, middle and highest tau
    of the map's grid, log colour scale; cells above tol are outlined."""
    from matplotlib.colors import LogNorm  # lazy: matplotlib (0.4 s import) only when a plot is drawn  # noqa: PLC0415
    from matplotlib.ticker import NullFormatter  # lazy: matplotlib (0.4 s import) only when a plot is drawn  # noqa: PLC0415

    plt = _plt()
    names = list(maps)
    allv = np.concatenate([np.asarray(m["errors"], dtype=float).ravel() for m in maps.values()])
    norm = LogNorm(vmin=max(float(allv.min()), 1e-8), vmax=float(allv.max()))
    fig, axes = plt.subplots(len(names), 3, figsize=(13, 3.8 * len(names)), constrained_layout=True, squeeze=False)
    for row, n in zip(axes, names):
        m = maps[n]
        E = np.asarray(m["errors"], dtype=float)
        l1, l2, tau = (np.asarray(a) for a in m["axes"])
        for ax, k in zip(row, (0, len(tau) // 2, len(tau) - 1)):
            im = ax.pcolormesh(l2, l1, E[:, :, k], norm=norm, cmap="viridis", shading="nearest")
            if tol is not None:
                hi = E[:, :, k] > tol
                for a, b in zip(*np.nonzero(hi)):
                    ax.plot(l2[b], l1[a], "rx", ms=6)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.yaxis.set_minor_formatter(NullFormatter())
            ax.set_title(f"{n}: tau = {tau[k]:.3g} s (max {E[:, :, k].max():.2e})")
            ax.set_xlabel("lambda2 (m/s)")
            ax.set_ylabel("lambda1 (m/s)")
        fig.colorbar(im, ax=row.tolist(), label="max |K - K_exact| / max|K|" + (f" (x: > {tol:g})" if tol else ""))
    return _save(fig, path)


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt  # lazy: matplotlib (0.4 s import) only when a plot is drawn  # noqa: PLC0415

    plt.close(fig)
    return path
