"""Evaluation of the operators: worst case over the kernel box, the design points, gain costs, the
closed-loop tables against exact backstepping and the markdown report (`cosim train evaluate`)."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cosim import metrics, plots
from cosim.controllers import make_controller
from cosim.operators import OPERATOR_CONTROLLERS
from cosim.simulate import simulate
from cosim.sumo.identify import IDENTIFIED_CALIBRATION
from cosim.sumo.scenarios import PRESETS as SUMO_PRESETS
from cosim.scenarios import get_scenario, scenario_names
from models.kernels import closed_form, kernel_errors, numerical_kernels
from models.operators.accuracy import point_errors, worst_case
from models.operators.box import KERNEL_BOX
from models.operators.datasets import KernelDataset, kernel_sample, paper_lambda1, sample_box
from models.operators.recipes import OUTLET_GRIDS, WORST_CASE_AXIS


# The I-80 calibrations of docs/calibration.md (tau 60 s, L = 500 m): the shipped fit at rho* = 320
# veh/km, its bootstrap bounds, the paper's curve, and lambda2 over the aggregation settings (2.2-3.9 m/s,
# taken with the extreme lambda1 of the bootstrap).
I80_CALIBRATIONS = (((6.88, 4.38, 60.0), "I-80 fit at rho* = 320 veh/km"),
                    ((6.66, 4.79, 60.0), "I-80 bootstrap bound (lambda1 low, lambda2 high)"),
                    ((7.14, 3.17, 60.0), "I-80 bootstrap bound (lambda1 high, lambda2 low)"),
                    ((6.27, 2.2, 60.0), "I-80 aggregation settings, lambda2 low"),
                    ((7.14, 2.2, 60.0), "I-80 aggregation settings, lambda2 low"),
                    ((6.27, 3.9, 60.0), "I-80 aggregation settings, lambda2 high"))


# The range the SUMO re-tune to the I-80 conditions may produce (lambda1 5-9 m/s, lambda2 2-6 m/s, tau
# 20-120 s on the 1000 m segment = 10-60 s at the training length): its corners.
SUMO_RETUNE_CORNERS = tuple(((a, b, c), "SUMO re-tune range, corner") for a in (5.0, 9.0) for b in (2.0, 6.0)
                            for c in (10.0, 60.0))


def design_points(box=None) -> list[dict]:
    """Every design point the project ships or produces, at the kernel operators' training length:
    the PDE presets, every SUMO scenario's design model (cosim/sumo/presets/*_calibration.json, length-scaled) and
    the identified one,
    the I-80 calibrations and the corners of the anticipated SUMO re-tune range. Each row: lambda1,
    lambda2, tau (s, at L = box.L), source, inside (the box)."""
    from models.operators.control import at_training_length  # lazy: torch (1.5 s import); `cosim --help` loads this module  # noqa: PLC0415

    box = box or KERNEL_BOX
    rows = []
    for n in scenario_names():
        rows.append((at_training_length(get_scenario(n).model, box.L)[0], f"PDE preset {n}"))
    for sumo in sorted(SUMO_PRESETS.glob("*_calibration.json")):
        m = get_scenario(str(sumo)).model
        name = sumo.name.removesuffix("_calibration.json")
        rows.append((at_training_length(m, box.L)[0], f"SUMO {name} design model (L = {m.L:g} m, tau {m.tau:g} s)"))
    identified = IDENTIFIED_CALIBRATION
    if identified.exists():
        m = get_scenario(str(identified)).model
        rows.append((at_training_length(m, box.L)[0], f"SUMO sumo-strong-waves identified model (L = {m.L:g} m, "
                                                      f"tau {m.tau:g} s)"))
    rows += list(I80_CALIBRATIONS) + list(SUMO_RETUNE_CORNERS)
    return [{"lambda1": float(p[0]), "lambda2": float(p[1]), "tau": float(p[2]), "source": src,
             "inside": box.contains(*p)} for p, src in rows]


def pinn_generalization(net, lambda2_values=(5.0, 10.0, 15.0, 18.0, 20.0, 22.0, 25.0)) -> list[dict]:
    """Errors of a (nominal) kernel network at other parameter values: lambda2 along the paper's family
    (lambda1 = (40 - lambda2)/2, tau = 60) and the demand / NGSIM presets."""
    from models.operators.training import evaluate_kernel_operator  # lazy: torch (1.5 s import); `cosim --help` loads this module  # noqa: PLC0415

    pts = [(float(paper_lambda1(l2)), l2, 60.0, "paper family") for l2 in lambda2_values]
    for nm in ("demand-high", "demand-low", "ngsim-calibrated"):
        m = get_scenario(nm).model
        pts.append((m.lambda1, m.lambda2, m.tau, nm))
    rows = []
    for l1, l2, tau, label in pts:
        Kw, Kv, _ = kernel_sample(l1, l2, tau, 500.0, 100)
        e = evaluate_kernel_operator(net, KernelDataset(np.array([[l1, l2, tau]]), Kw[None], Kv[None], 500.0, 100, {}))
        rows.append({"lambda1": l1, "lambda2": l2, "tau": tau, "case": label, "max_rel_err": e["max_rel_err"],
                     "max_abs_err": e["max_abs_err"], "mean_abs_err": e["mean_abs_err"]})
    return rows


def gain_costs(model, operators: dict, N: int = 100, repeat: int = 20) -> dict:
    """Seconds to obtain the gains for a new parameter value: numerical kernel solve (N grid, whole
    triangle), closed form (whole triangle), and each kernel operator's inference at the N + 1 outlet
    points (what the controller uses) and on the whole triangle; best of `repeat`."""
    from models.operators.control import model_params  # lazy: torch (1.5 s import); `cosim --help` loads this module  # noqa: PLC0415

    def best(f, n=repeat):
        ts = []
        for _ in range(n):
            t0 = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t0)
        return min(ts)

    out = {"numerical_solve_s": best(lambda: numerical_kernels(model, N)),
           "closed_form_s": best(lambda: closed_form(model, N))}
    s = np.linspace(0.0, model.L, N + 1)
    for name, op in operators.items():
        # DeepONets cache their trunk basis per point set: the first call on a new grid also evaluates
        # the trunk (timed apart, cache cleared); the repeats are the cost for a new parameter value
        if hasattr(op.net, "clear_basis_cache"):
            op.net.clear_basis_cache()
            t0 = time.perf_counter()
            op.for_model(model, N)
            out[f"{name}_triangle_first_call_on_grid_s"] = time.perf_counter() - t0
        out[f"{name}_outlet_inference_s"] = best(lambda op=op: op.outlet(*model_params(model), s, L=model.L))
        out[f"{name}_triangle_inference_s"] = best(lambda op=op: op.for_model(model, N), max(3, repeat // 4))
    return out


def worst_case_report(ops: dict) -> tuple[dict, dict, list]:
    """Worst case of each box-trained kernel operator (not the PINN) over its box: the tensor grid
    (WORST_CASE_AXIS per axis) + the held-out Latin hypercube (box-test: seed 1, 200 points, solved
    here), N = 100 triangle and the outlet grids OUTLET_GRIDS; and the error of each design point."""
    wc, maps, dp = {}, {}, design_points()
    held = {}
    for n, op in ops.items():
        if op.kind != "kernel-deeponet":
            continue
        box = op.box
        key = (tuple(box.lo), tuple(box.hi), box.L)
        if key not in held:
            P = sample_box(box, 200, 1, "lhs")
            ks = [kernel_sample(*p, box.L, 100) for p in P]
            held[key] = KernelDataset(P, np.stack([k[0] for k in ks]), np.stack([k[1] for k in ks]), box.L, 100,
                                      {"name": "box-test"})
        wc[n], maps[n] = worst_case(op.net, box, WORST_CASE_AXIS, Ns=(100,), outlet_nx=OUTLET_GRIDS,
                                    held_out=held[key])
        inside = [r for r in dp if box.contains(r["lambda1"], r["lambda2"], r["tau"])]
        e = point_errors(op.net, np.array([[r["lambda1"], r["lambda2"], r["tau"]] for r in inside]), box.L,
                         (100,), OUTLET_GRIDS)["max"] if inside else []
        it = iter(e)
        for r in dp:
            r[n] = float(next(it)) if box.contains(r["lambda1"], r["lambda2"], r["tau"]) else None
    return wc, maps, dp


def format_worst_case(wc: dict, dp: list | None = None) -> str:
    L = ["Worst case over the whole box (tensor grid + held-out Latin hypercube; N = 100 triangle and the "
         f"outlet cell centres of nx = {', '.join(map(str, OUTLET_GRIDS))}), max abs error / max|K|:",
         f"{'operator':14s} {'n':>5s} {'max':>10s} {'p95':>10s} {'median':>10s}  argmax (lambda1, lambda2, tau)"]
    for n, w in wc.items():
        a = w["argmax"]
        L.append(f"{n:14s} {w['n']:5d} {w['max']:10.3e} {w['p95']:10.3e} {w['median']:10.3e}  "
                 f"({a['lambda1']:.4g}, {a['lambda2']:.4g}, {a['tau']:.4g})")
        for k, v in w.get("per_set", {}).items():
            L.append(f"  {k:30s} n {v['n']:4d}  max {v['max']:.3e}  p95 {v['p95']:.3e}  median {v['median']:.3e}")
    if dp:
        names = [n for n in wc]
        L.append("\nDesign points (at L = 500 m), max abs error / max|K|:")
        L.append(f"{'lambda1':>8s} {'lambda2':>8s} {'tau':>6s} " + " ".join(f"{n:>13s}" for n in names) + "  source")
        for r in dp:
            vals = " ".join(f"{r[n]:13.3e}" if r.get(n) is not None else f"{'outside':>13s}" for n in names)
            L.append(f"{r['lambda1']:8.3f} {r['lambda2']:8.3f} {r['tau']:6.1f} {vals}  {r['source']}")
    return "\n".join(L)


def evaluate_operators(T: float = 300.0, plants=("nonlinear", "linear"), names=None, N: int = 100,
                       keep: dict | None = None) -> dict:
    """Paper-style tables on the paper nominal scenario: closed-loop errors against exact backstepping,
    traffic indices in % of backstepping, per-step cost; kernel errors; gain acquisition cost.
    keep: if given, filled with the kernels ("kernels": name -> Kernels, "exact") and the closed-loop
    results ("results": plant -> [Result, ...], the reference first) for the plots."""
    from models.operators.control import KernelOperator  # lazy: torch (1.5 s import); `cosim --help` loads this module  # noqa: PLC0415

    names = list(names or OPERATOR_CONTROLLERS)
    rep = {"scenario": "paper-nominal", "T_s": T, "closed_loop": {}, "kernels": {}, "gain_cost": {}}
    base = get_scenario("paper-nominal", T=T)
    exact = numerical_kernels(base.model, N)
    ops = {n: KernelOperator.load(n) for n in names if n.endswith("-kernels")}
    kept = {"exact": exact, "kernels": {}, "results": {}}
    for n, op in ops.items():
        kept["kernels"][n] = op.for_model(base.model, N)
        rep["kernels"][n] = kernel_errors(kept["kernels"][n], exact)
    rep["worst_case"], kept["error_maps"], rep["design_points"] = worst_case_report(ops)
    rep["gain_cost"] = gain_costs(base.model, ops, N)
    for plant in plants:
        sc = base.with_(plant=plant)
        ref = simulate(sc, make_controller("backstepping", sc))
        rows = []
        kept["results"][plant] = [ref]
        for n in names:
            r = simulate(sc, make_controller(n, sc))
            kept["results"][plant].append(r)
            rows.append({"controller": n, **metrics.errors_vs(r, ref), **metrics.indices_percent(r, ref),
                         "per_step_us": r.timings["per_step_controller_s"] * 1e6,
                         "rel_norm_final": float(r.rel_norm[-1]), "convergence_time_s": metrics.convergence_time(r)})
        rows.append({"controller": "backstepping (reference)", **metrics.errors_vs(ref, ref),
                     **metrics.indices_percent(ref, ref), "per_step_us": ref.timings["per_step_controller_s"] * 1e6,
                     "rel_norm_final": float(ref.rel_norm[-1]), "convergence_time_s": metrics.convergence_time(ref)})
        rep["closed_loop"][plant] = rows
    if keep is not None:
        keep.update(kept)
    return rep


def write_evaluation_report(rep: dict, kept: dict, out: Path, text: str | None = None) -> Path:
    """out/report.md: the evaluation tables (text: ``format_evaluation(rep)`` if not given) and plots of
    the kernels, the kernel errors against the numerical solver, the closed-loop density fields, q_out(t)
    and the relative norms."""
    out.mkdir(parents=True, exist_ok=True)
    exact = kept["exact"]
    figs = [plots.kernels_plot(exact.Kw, exact.Kv, exact.L, out / "kernels_exact.png",
                               "exact kernels (numerical solver), paper nominal")]
    for n, k in kept["kernels"].items():
        figs.append(plots.kernels_plot(k.Kw, k.Kv, k.L, out / f"kernels_{n}.png", f"{n}, paper nominal"))
    if kept["kernels"]:
        figs.append(plots.kernel_errors_plot(exact, kept["kernels"], out / "kernel_errors.png"))
    if kept.get("error_maps"):
        figs.append(plots.error_map_slices(kept["error_maps"], out / "worst_case_error_slices.png"))
    for plant, results in kept["results"].items():
        figs.append(plots.comparison_fields(results, out / f"closed_loop_{plant}_fields.png"))
        figs.append(plots.comparison(results, out / f"closed_loop_{plant}_outflow_norm.png"))
    text = format_evaluation(rep) if text is None else text
    body = ["# Operator evaluation (paper nominal)", "", "Made by `cosim train evaluate`.", "", "```", text, "```", ""]
    body += [f"![{f.stem}]({f.name})" for f in figs]
    path = out / "report.md"
    path.write_text("\n".join(body) + "\n")
    return path


def format_evaluation(rep: dict) -> str:
    L = []
    if rep.get("worst_case"):
        L += [format_worst_case(rep["worst_case"], rep.get("design_points")), ""]
    L += [f"Kernel errors on the paper nominal case (N = 100 grid), against the numerical solver:",
         f"{'operator':16s} {'max abs':>10s} {'mean abs':>10s} {'max/max|K|':>11s} {'mean/max|K|':>11s}"]
    for n, e in rep["kernels"].items():
        L.append(f"{n:16s} {e['max_abs_err']:10.3e} {e['mean_abs_err']:10.3e} {e['max_rel_err']:11.3e} "
                 f"{e['mean_rel_err']:11.3e}")
    g = rep["gain_cost"]
    L.append("\nCost to obtain the gains for a new parameter value (best of 20, this CPU):")
    for k, v in g.items():
        L.append(f"  {k:32s} {v * 1e3:9.3f} ms   ({v / g['numerical_solve_s']:.3g} x numerical solve)")
    for plant, rows in rep["closed_loop"].items():
        L.append(f"\nClosed loop, paper nominal, {plant} plant, T = {rep['T_s']:g} s, errors against exact backstepping "
                 "(rho veh/km, v km/h):")
        L.append(f"{'controller':26s} {'MSE_rho %':>10s} {'MSE_v %':>10s} {'max|drho|':>9s} {'mean|drho|':>10s} "
                 f"{'max|dv|':>8s} {'mean|dv|':>8s} {'fuel %':>7s} {'comf %':>7s} {'TTT %':>7s} {'us/step':>8s}")
        for r in rows:
            L.append(f"{r['controller']:26s} {100 * r['mse_rho']:10.3e} {100 * r['mse_v']:10.3e} "
                     f"{r['max_abs_rho_veh_km']:9.3g} {r['mean_abs_rho_veh_km']:10.3g} {r['max_abs_v_km_h']:8.3g} "
                     f"{r['mean_abs_v_km_h']:8.3g} {r['fuel_pct']:7.2f} {r['comfort_pct']:7.2f} {r['ttt_pct']:7.2f} "
                     f"{r['per_step_us']:8.2f}")
    return "\n".join(L)
