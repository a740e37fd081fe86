"""Controller registry (data): name -> factory, kind, actuators, plants, default groups and weights.

Adding a controller is one class and one entry of REGISTRY; the CLI, the comparisons, the studies,
`cosim list` and the registry test read it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from models.cascade import Cascade, CascadeBackstepping
from models.control import PI, ActuatorLimits, Alinea, Backstepping, Limited, OpenLoop, PIAlinea
from models.fd import DesignModel
from models.fixed_limits import FixedLimits
from models.rl import ActionScaling, PolicyController, default_limits, load_policy
from models.operators.shipped import SHIPPED, WEIGHTS_DIR
from models.specialist import Specialist, SpecialistParams
from models.two_sided import TwoSidedBackstepping, VSLBackstepping

from .operators import make_operator_controller
from .scenarios import InitialCondition, Scenario
from .simulate import simulate


# The PI gain rule (docs/theory.md, section 3): a grid search on the linearized plant of the same design model,
# stop-and-go initial condition, nx = 100, over T = 4 t_F; the gains minimize the time integral of the
# relative state norm. kp from -1 to 0.2 in steps of 0.1, then ki in {0, +-1e-3, +-3e-3} 1/s at the best kp.
PI_KP_GRID = tuple(np.round(np.arange(-1.0, 0.21, 0.1), 10))
PI_KI_GRID = (0.0, -1e-3, 1e-3, -3e-3, 3e-3)


def _pi_cost(sc: Scenario, kp: float, ki: float) -> float:
    r = simulate(sc, PI(sc.model, kp, ki))
    return float(np.trapezoid(r.rel_norm, r.t) / r.t[-1]) if np.isfinite(r.rel_norm).all() else np.inf


@lru_cache(maxsize=32)
def tune_pi(model: DesignModel) -> tuple[float, float, float]:
    """PI gains (kp, ki) by the documented grid search; returns (kp, ki, cost)."""
    eq = model.eq
    sc = Scenario("pi-tuning", eq.fd, eq.rho_star, tau=model.tau, L=model.L, ic=InitialCondition("stop-and-go"),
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


@dataclass(frozen=True)
class ControllerEntry:
    """One controller of the registry.

    factory(scenario, options) -> controller (options: the keyword options of ``make_controller``).
    kind: "model-based" (designed on the ARZ model), "baseline" (practitioners' law), "operator"
    (a neural operator; available when its shipped checkpoint `weights` exists), "inlet" (commands
    the inlet, or a speed-limit zone) or "learned" (a policy trained by reinforcement learning,
    ``models.rl``; available when its shipped `weights` exist; in no default group). actuators: the named
    actuators it commands ("outlet", "inlet", "gantries": the flow across every gantry inside the segment,
    "limits": the speed limit of every zone, the inlet's and the gantries'). plants: where it applies
    ("nonlinear", "linear", "sumo"). groups: the default sets it belongs to ("compare": `cosim compare` and
    the main job's PDE tables; "sumo-compare": `cosim sumo-compare` and the main job's SUMO table;
    "sumo-vsl": added to `cosim sumo-compare`'s default set on a scenario with a speed-limit zone, not to
    the main job).
    scenarios: the PDE presets it applies to (None: any design model inside its own limits).
    """

    name: str
    kind: str
    factory: Callable
    description: str
    actuators: tuple[str, ...] = ("outlet",)
    plants: tuple[str, ...] = ("nonlinear", "linear", "sumo")
    groups: frozenset = frozenset({"compare"})
    weights: str | None = None
    scenarios: tuple[str, ...] | None = None

    @property
    def available(self) -> bool:
        return self.weights is None or (WEIGHTS_DIR / self.weights).exists()


def _pi(sc: Scenario, kp: float | None = None, ki: float | None = None, **_):
    model = sc.model
    if kp is None:
        kp_t, ki_t, _c = tune_pi(model)
        kp, ki = kp_t, (ki_t if ki is None else ki)
    return PI(model, kp, 0.0 if ki is None else ki)


def held_meter(controller, sc: Scenario) -> Limited:
    """The controller with its outlet command never below q* (on SUMO: the ramp meter never above the fixed
    rate; it may hold the ramp back, never let more in)."""
    return Limited(controller, ActuatorLimits(q_min=sc.model.eq.q_star))


def _cascade(meter_held: bool):
    name = "cascade-held-meter" if meter_held else "cascade-backstepping"

    def build(sc: Scenario, gantries: tuple[float, ...] = (), N: int = 100, **_):
        if not gantries:
            raise ValueError(f"{name} needs gantries inside the segment (network gantries)")
        c = CascadeBackstepping(Cascade(sc.model, tuple(gantries)), N=N, name=name)
        return held_meter(c, sc) if meter_held else c
    return build


def _specialist(sc: Scenario, gantries: tuple[float, ...] = (), zone_length: float = 0.0, **_):
    if not zone_length > 0:
        raise ValueError("specialist needs speed-limit zones (network vsl_length > 0)")
    return Specialist(sc.model, tuple(gantries), zone_length, SpecialistParams.for_model(sc.model))


def _operator(name: str):
    def build(sc: Scenario, **options):
        return make_operator_controller(name, sc, **options)
    return build


_PDE = ("nonlinear", "linear")
_ALL_GROUPS = frozenset({"compare", "sumo-compare"})
REGISTRY: dict[str, ControllerEntry] = {e.name: e for e in (
    ControllerEntry("open-loop", "model-based", lambda sc, **_: OpenLoop(sc.model),
           "the outlet passes q* (on SUMO: the fixed-rate meter, the paired baseline)", groups=_ALL_GROUPS),
    ControllerEntry("backstepping", "model-based", lambda sc, **_: Backstepping(sc.model, "closed-form"),
           "exact backstepping, closed-form kernels", groups=_ALL_GROUPS),
    ControllerEntry("backstepping-numerical", "model-based",
           lambda sc, N=100, **_: Backstepping(sc.model, "numerical", N=N),
           "exact backstepping, kernels by the numerical solver (N nodes)"),
    ControllerEntry("pi", "model-based", _pi, "PI on z(0) after cancelling the outlet reflection (gains by grid search)",
           groups=_ALL_GROUPS),
    ControllerEntry("alinea", "baseline", lambda sc, **_: Alinea(sc.model),
           "ALINEA-type integral feedback of the outlet density", groups=frozenset({"sumo-compare"})),
    ControllerEntry("pi-alinea", "baseline",
           lambda sc, outflow_range=None, **_: PIAlinea(sc.model, q_range=outflow_range or (0.0, float("inf"))),
           "PI-ALINEA (Wang et al. 2014) on the outlet density, for a bottleneck downstream of the merge",
           groups=frozenset({"sumo-compare"})),
    *(ControllerEntry(n, "operator", _operator(n), d, weights=f"{SHIPPED[n]}.pt", **kw) for n, d, kw in (
        ("no-kernels", "backstepping with DeepONet kernels", dict(groups=_ALL_GROUPS)),
        ("pino-kernels", "backstepping with physics-informed DeepONet kernels (half the data)", dict(groups=_ALL_GROUPS)),
        ("pinn-kernels", "backstepping with PINN kernels (fitted at the paper nominal point only)",
         dict(plants=_PDE, scenarios=("paper-nominal",))),
        ("no-control-paper", "the paper's lambda2 -> open-loop sequence (paper family, reproduction)",
         dict(plants=_PDE, scenarios=("paper-nominal",))),
        ("no-control-feedback", "state-feedback operator (parameters, w, z) -> q_out", dict(groups=_ALL_GROUPS)))),
    ControllerEntry("vsl-backstepping", "inlet", lambda sc, **_: VSLBackstepping(sc.model),
           "inlet law alone (outlet at q*): speed-limit actuator at x = 0 (SUMO: scenarios with a VSL zone)",
           actuators=("inlet",)),
    ControllerEntry("two-sided-backstepping", "inlet", lambda sc, **_: TwoSidedBackstepping(sc.model, "closed-form"),
           "inlet law + outlet backstepping (closed form): convergence in max(L/lambda1, L/lambda2)",
           actuators=("inlet", "outlet")),
    ControllerEntry("two-sided-held-meter", "inlet",
           lambda sc, **_: held_meter(TwoSidedBackstepping(sc.model, "closed-form", name="two-sided-held-meter"), sc),
           "the two-sided law with its outlet command never below q* (the ramp meter never above the fixed rate)",
           actuators=("inlet", "outlet"), groups=frozenset()),
    ControllerEntry("two-sided-backstepping-numerical", "inlet",
           lambda sc, N=100, **_: TwoSidedBackstepping(sc.model, "numerical", N=N),
           "the same with numerical kernels", actuators=("inlet", "outlet")),
    ControllerEntry("cascade-backstepping", "inlet", _cascade(False),
           "gantries in the inlet role + two-sided outlet law on the last sub-segment (SUMO: scenarios with gantries)",
           actuators=("inlet", "gantries", "outlet"), plants=("sumo",), groups=frozenset()),
    ControllerEntry("cascade-held-meter", "inlet", _cascade(True),
           "the cascade with its outlet command never below q* (the ramp meter never above the fixed rate)",
           actuators=("inlet", "gantries", "outlet"), plants=("sumo",), groups=frozenset()),
    ControllerEntry("specialist", "inlet", _specialist,
           "SPECIALIST (Hegyi et al. 2008): speed limits upstream of a moving jam by shock-wave theory, meter at q*",
           actuators=("limits",), plants=("sumo",), groups=frozenset({"sumo-vsl"})),
    ControllerEntry("fixed-limits", "inlet", lambda sc, gantries=(), **_: FixedLimits(sc.model, tuple(gantries)),
           "every speed-limit zone at a fixed 50 km/h, meter at q* (the static limit; beside the laws that hold "
           "their zones at that floor)", actuators=("limits",), plants=("sumo",), groups=frozenset()),
    ControllerEntry("ppo-arz", "learned", lambda sc, **_: _learned("ppo-arz", sc),
           "PPO policy trained on cosim/ARZ-v0 (paper and demand presets; learned baseline)", plants=_PDE,
           groups=frozenset(), weights="ppo_arz.pt"),
    ControllerEntry("ppo-sumo", "learned", lambda sc, outflow_range=None, **_: _learned("ppo-sumo", sc, outflow_range),
           "PPO policy trained on cosim/SUMO-ramp-v0 (the default scenario, development seeds 1-20, 45 min); its action spans "
           "the meter's range of the plant it runs on", plants=("sumo",),
           groups=frozenset(), weights="ppo_sumo.pt"),
)}

ZONE_ACTUATORS = frozenset({"inlet", "gantries", "limits"})  # actuators that need a speed-limit zone


def _learned(name: str, sc: Scenario, outflow_range: tuple[float, float] | None = None):
    """A shipped learned policy (``models.rl``) as a controller on scenario sc's equilibrium: its actions
    scaled over the scenario's outlet limits (PDE policies) or over the meter's outflow range of the SUMO
    plant it runs on (``outflow_range``; the range it was trained on when not given)."""
    family = "pde" if name == "ppo-arz" else "sumo"
    policy, info = load_policy(WEIGHTS_DIR / REGISTRY[name].weights, family)
    eq = sc.eq
    if info["scaling"] == "scenario":
        scaling = ActionScaling(("outlet",), *zip(default_limits(eq.q_star, sc.q_min, sc.q_max)))
    elif outflow_range is not None and tuple(info["scaling"]["actuators"]) == ("outlet",):
        scaling = ActionScaling(("outlet",), (float(outflow_range[0]),), (float(outflow_range[1]),))
    else:
        scaling = ActionScaling(info["scaling"]["actuators"], info["scaling"]["low"], info["scaling"]["high"])
    return PolicyController(policy, (eq.rho_star, eq.v_star), scaling, info["sensing"], name=name)



def controller_names() -> list[str]:
    """Every controller that can be built here (operators only where their checkpoint is installed)."""
    return [n for n, e in REGISTRY.items() if e.available]


def controllers_in(group: str, plant: str | None = None) -> list[str]:
    """The available controllers of a default group (see ControllerEntry), optionally applicable to a plant."""
    return [n for n, e in REGISTRY.items() if e.available and group in e.groups and (plant is None or plant in e.plants)]


def unknown_controller(name: str, option: str | None = None) -> Exception:
    """The error for a name that cannot be built here: an operator whose shipped weights file is missing
    says so (and how to make it); any other name lists the allowed ones."""
    e = REGISTRY.get(name)
    if e is not None and not e.available:
        return FileNotFoundError(f"{option or 'controller'} {name}: its weights file {WEIGHTS_DIR / e.weights} is missing "
                                 f"(train it with `cosim train {name} --install`)")
    return ValueError(f"unknown controller {name!r}{f' ({option})' if option else ''}; "
                      f"allowed: {', '.join(controller_names())}")


def controller_entry(name: str) -> ControllerEntry:
    """The registry entry of a name that can be built here (see unknown_controller otherwise)."""
    e = REGISTRY.get(name)
    if e is None or not e.available:
        raise unknown_controller(name)
    return e


def make_controller(name: str, sc: Scenario, *, N: int = 100, kp: float | None = None,
                    ki: float | None = None, gantries: tuple[float, ...] = (), zone_length: float = 0.0,
                    outflow_range: tuple[float, float] | None = None, **operator_options):
    """Build the named controller for scenario sc (design model = the scenario's own). gantries, zone_length:
    the road's speed-limit layout (SUMO: NetworkParams.gantries, vsl_length) for the controllers that use
    it; outflow_range: the meter's outflow range (veh/s) for those that keep a state inside it."""
    e = controller_entry(name)
    if e.kind == "operator":
        return e.factory(sc, **operator_options)
    if operator_options:
        raise ValueError(f"controller {name!r} takes no operator options ({', '.join(operator_options)})")
    if name == "pi":
        return e.factory(sc, kp=kp, ki=ki)
    return e.factory(sc, N=N, gantries=tuple(gantries), zone_length=float(zone_length), outflow_range=outflow_range)
