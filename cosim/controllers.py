"""Controller registry: names -> controllers built from a scenario's design model."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from models.control import PI, Alinea, Backstepping, OpenLoop
from models.fd import DesignModel
from models.two_sided import TwoSidedBackstepping, VSLBackstepping

from .scenarios import InitialCondition, Scenario

CORE_CONTROLLERS = ("open-loop", "backstepping", "backstepping-numerical", "pi")
BASELINES = ("alinea",)  # practitioners' baseline: integral feedback on the outlet density
# controllers that command the inlet (PDE plants): the inlet law alone, and inlet + outlet
INLET_CONTROLLERS = ("vsl-backstepping", "two-sided-backstepping", "two-sided-backstepping-numerical")

# The PI gain rule (docs/theory.md, section 3): a grid search on the linearized plant of the same design model,
# stop-and-go initial condition, nx = 100, over T = 4 t_F; the gains minimize the time integral of the
# relative state norm. kp from -1 to 0.2 in steps of 0.1, then ki in {0, +-1e-3, +-3e-3} 1/s at the best kp.
PI_KP_GRID = tuple(np.round(np.arange(-1.0, 0.21, 0.1), 10))
PI_KI_GRID = (0.0, -1e-3, 1e-3, -3e-3, 3e-3)


def controller_names() -> list[str]:
    from .operators_registry import OPERATOR_CONTROLLERS  # noqa: PLC0415  (operators are optional)

    return list(CORE_CONTROLLERS) + list(BASELINES) + list(OPERATOR_CONTROLLERS) + list(INLET_CONTROLLERS)


def unknown_controller(name: str, option: str | None = None) -> Exception:
    """The error for a controller name that is not registered: an operator controller whose shipped
    weights file is missing says so (and how to make it); any other name lists the allowed ones."""
    from .operators_registry import ALL_OPERATOR_CONTROLLERS, weights_file  # noqa: PLC0415

    if name in ALL_OPERATOR_CONTROLLERS:
        return FileNotFoundError(f"{option or 'controller'} {name}: its weights file {weights_file(name)} is missing "
                                 f"(train it with `cosim train {name}`)")
    return ValueError(f"unknown controller {name!r}{f' ({option})' if option else ''}; "
                      f"allowed: {', '.join(controller_names())}")


def _pi_cost(sc: Scenario, kp: float, ki: float) -> float:
    from .simulate import simulate  # noqa: PLC0415

    r = simulate(sc, PI(sc.model, kp, ki))
    return float(np.trapezoid(r.rel_norm, r.t) / r.t[-1]) if np.isfinite(r.rel_norm).all() else np.inf


@lru_cache(maxsize=32)
def tune_pi(model: DesignModel) -> tuple[float, float, float]:
    """PI gains (kp, ki) by the documented grid search; returns (kp, ki, cost)."""
    from .scenarios import Scenario as _S  # noqa: PLC0415

    eq = model.eq
    sc = _S("pi-tuning", eq.fd, eq.rho_star, tau=model.tau, L=model.L, ic=InitialCondition("stop-and-go"),
            T=4.0 * model.t_F, nx=100, plant="linear")
    costs = {}
    for kp in PI_KP_GRID:
        try:
            costs[(kp, 0.0)] = _pi_cost(sc, kp, 0.0)
        except (FloatingPointError, ValueError):
            costs[(kp, 0.0)] = np.inf
    kp_best = min(costs, key=costs.get)[0]
    for ki in PI_KI_GRID[1:]:
        try:
            costs[(kp_best, ki)] = _pi_cost(sc, kp_best, ki)
        except (FloatingPointError, ValueError):
            costs[(kp_best, ki)] = np.inf
    (kp, ki) = min(costs, key=costs.get)
    return float(kp), float(ki), float(costs[(kp, ki)])


# controllers built from the design model alone (and the kernel solver's nodes N): name -> factory
_MODEL_FACTORIES = {
    "open-loop": lambda model, N: OpenLoop(model),
    "backstepping": lambda model, N: Backstepping(model, "closed-form"),
    "backstepping-numerical": lambda model, N: Backstepping(model, "numerical", N=N),
    "alinea": lambda model, N: Alinea(model),
    "vsl-backstepping": lambda model, N: VSLBackstepping(model),
    "two-sided-backstepping": lambda model, N: TwoSidedBackstepping(model, "closed-form"),
    "two-sided-backstepping-numerical": lambda model, N: TwoSidedBackstepping(model, "numerical", N=N),
}


def make_controller(name: str, sc: Scenario, *, N: int = 100, kp: float | None = None,
                    ki: float | None = None, **operator_options):
    """Build the named controller for scenario sc (design model = the scenario's own)."""
    model = sc.model
    simple = _MODEL_FACTORIES.get(name)
    if simple is not None:
        return simple(model, N)
    if name == "pi":
        if kp is None:
            kp_t, ki_t, _ = tune_pi(model)
            kp, ki = kp_t, (ki_t if ki is None else ki)
        return PI(model, kp, 0.0 if ki is None else ki)
    try:
        from .operators_registry import OPERATOR_CONTROLLERS, make_operator_controller  # noqa: PLC0415
    except ImportError:  # pragma: no cover - operators not installed
        OPERATOR_CONTROLLERS = ()
    if name in OPERATOR_CONTROLLERS:
        return make_operator_controller(name, sc, **operator_options)
    raise unknown_controller(name)
