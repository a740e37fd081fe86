"""Scenarios as data: parameter sets and initial conditions (docs/theory.md, section 1)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from models.fd import DesignModel, Equilibrium, Greenshields, ThreeParameter, fd_from_dict

IC_NAMES = ("stop-and-go", "stop-and-go-density", "low-frequency", "linear")
PLANTS = ("nonlinear", "linear")


@dataclass(frozen=True)
class InitialCondition:
    """A deviation field from equilibrium.

    kind: one of IC_NAMES, or "field" for user-supplied rho(x), v(x) (arrays on the plant's cells,
    or any grid: interpolated). amplitude: relative amplitude (stop-and-go 0.1, low-frequency 0.05,
    linear 0.05 at x = L).
    """

    kind: str = "stop-and-go"
    amplitude: float | None = None
    x: tuple | None = None
    rho: tuple | None = None
    v: tuple | None = None

    def __post_init__(self) -> None:
        if self.kind not in IC_NAMES + ("field",):
            raise ValueError(f"unknown initial condition {self.kind!r}; allowed: {', '.join(IC_NAMES)}, field")
        if self.amplitude is not None and not (0.0 <= self.amplitude < 0.5):
            raise ValueError(f"initial-condition amplitude must lie in [0, 0.5), got {self.amplitude}")
        if self.kind == "field" and (self.x is None or self.rho is None or self.v is None):
            raise ValueError("a 'field' initial condition needs x, rho and v")

    def deviations(self, eq: Equilibrium, L: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho, v, q~_linear) on the points x; q~_linear is the flow deviation for the linear plant."""
        rs, vs, qs = eq.rho_star, eq.v_star, eq.q_star
        k = self.kind
        if k == "field":
            rho = np.interp(x, self.x, self.rho)
            v = np.interp(x, self.x, self.v)
            return rho, v, rs * (v - vs) + vs * (rho - rs)
        if k == "stop-and-go-density":
            a = 0.1 if self.amplitude is None else self.amplitude
            sn = np.sin(3 * np.pi * x / L)
            rho, v = rs * (1 + a * sn), vs * (1 - a * sn)
            return rho, v, rs * (v - vs) + vs * (rho - rs)
        if k == "stop-and-go":
            a, shape = (0.1 if self.amplitude is None else self.amplitude), np.sin(3 * np.pi * x / L)
        elif k == "low-frequency":
            a, shape = (0.05 if self.amplitude is None else self.amplitude), np.sin(np.pi * x / L)
        else:  # linear: a lane closure downstream, deviations growing linearly along the road
            a, shape = (0.05 if self.amplitude is None else self.amplitude), x / L
        q, v = qs * (1 + a * shape), vs * (1 - a * shape)
        return q / v, v, q - qs


@dataclass(frozen=True)
class Scenario:
    """One PDE closed-loop experiment. Units SI; T, dt in s; L in m; nx cells.

    dt: control period (s); None picks 0.9 of the CFL limit of the initial state.
    q_min/q_max: actuator limits on the commanded outflow (veh/s).
    q_in_min/q_in_max: limits on the commanded inflow of an inlet actuator (veh/s); inlet_hold: the
    shortest time (s) between two changes of the inlet command (a speed-limit gantry changes every few
    seconds); used only by controllers that command the inlet.
    """

    name: str
    fd: Greenshields | ThreeParameter
    rho_star: float
    tau: float = 60.0
    L: float = 500.0
    ic: InitialCondition = field(default_factory=InitialCondition)
    T: float = 300.0
    dt: float | None = None
    nx: int = 100
    plant: str = "nonlinear"
    q_min: float = 0.0
    q_max: float = math.inf
    inflow_pulse: tuple[float, float, float] | None = None  # (relative size, start s, duration s)
    q_in_min: float = 0.0
    q_in_max: float = math.inf
    inlet_hold: float = 0.0

    def __post_init__(self) -> None:
        if self.inflow_pulse is not None:
            size, start, dur = self.inflow_pulse
            if not (-0.5 < size < 0.5 and start >= 0 and dur > 0):
                raise ValueError(f"inflow pulse (size, start, duration) needs |size| < 0.5, start >= 0, "
                                 f"duration > 0, got {self.inflow_pulse}")
        if self.plant not in PLANTS:
            raise ValueError(f"unknown plant {self.plant!r}; allowed: {', '.join(PLANTS)}")
        for nm in ("tau", "L", "T"):
            v = getattr(self, nm)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"scenario {nm} must be positive, got {v!r}")
        if not (0.0 <= self.q_in_min < self.q_in_max):
            raise ValueError(f"inlet limits need 0 <= q_in_min < q_in_max (veh/s), got [{self.q_in_min}, {self.q_in_max}]")
        if not (math.isfinite(self.inlet_hold) and self.inlet_hold >= 0):
            raise ValueError(f"inlet hold must be >= 0 s, got {self.inlet_hold!r}")
        if self.dt is not None and not (self.dt > 0):
            raise ValueError(f"scenario dt must be positive, got {self.dt!r}")
        if int(self.nx) != self.nx or self.nx < 8:
            raise ValueError(f"nx must be an integer >= 8, got {self.nx!r}")
        self.model  # validates the equilibrium (congested) eagerly
        if self.plant == "nonlinear":
            self._check_initial_density()

    def _check_initial_density(self) -> None:
        """Refuse an initial condition whose density exceeds the jam density on the plant's cells."""
        x = (np.arange(self.nx) + 0.5) * self.L / self.nx
        rho = self.ic.deviations(self.eq, self.L, x)[0]
        rho_m = self.fd.rho_m
        if rho.max() > rho_m:
            j = int(np.argmax(rho))
            what = ("the initial field" if self.ic.kind == "field" else
                    f"initial condition {self.ic.kind} (amplitude {self.ic.amplitude if self.ic.amplitude is not None else 'default'})")
            raise ValueError(f"{what} reaches {rho[j] * 1e3:.1f} veh/km at x = {x[j]:.0f} m, above the jam density "
                             f"rho_m = {rho_m * 1e3:.1f} veh/km of scenario {self.name}: lower the amplitude")

    @property
    def eq(self) -> Equilibrium:
        return Equilibrium(self.fd, self.rho_star)

    @property
    def model(self) -> DesignModel:
        return DesignModel(self.eq, self.tau, self.L)

    def with_(self, **kw) -> "Scenario":
        return replace(self, **kw)

    def to_dict(self) -> dict:
        """Lossless (``Scenario.from_dict`` inverts it, JSON-safe); "model" is derived, for readers."""
        ic = {"kind": self.ic.kind, "amplitude": self.ic.amplitude}
        if self.ic.kind == "field":
            ic.update(x=[float(u) for u in self.ic.x], rho=[float(u) for u in self.ic.rho],
                      v=[float(u) for u in self.ic.v])
        return {"name": self.name, "fd": self.fd.to_dict(), "rho_star": self.rho_star, "tau": self.tau,
                "L": self.L, "ic": ic, "T": self.T,
                "dt": self.dt, "nx": self.nx, "plant": self.plant, "q_min": self.q_min,
                "q_max": None if math.isinf(self.q_max) else self.q_max, "inflow_pulse": self.inflow_pulse,
                "q_in_min": self.q_in_min, "q_in_max": None if math.isinf(self.q_in_max) else self.q_in_max,
                "inlet_hold": self.inlet_hold,
                "model": self.model.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "Scenario":
        """The scenario of ``to_dict`` (extra keys such as the derived "model" are ignored)."""
        ic = d.get("ic") or {}
        arrays = {k: tuple(float(u) for u in ic[k]) for k in ("x", "rho", "v") if ic.get(k) is not None}
        pulse = d.get("inflow_pulse")
        return cls(name=d["name"], fd=fd_from_dict(d["fd"]), rho_star=float(d["rho_star"]), tau=float(d["tau"]),
                   L=float(d["L"]), ic=InitialCondition(ic.get("kind", "stop-and-go"), ic.get("amplitude"), **arrays),
                   T=float(d["T"]), dt=None if d.get("dt") is None else float(d["dt"]), nx=int(d["nx"]),
                   plant=d.get("plant", "nonlinear"), q_min=float(d.get("q_min", 0.0)),
                   q_max=math.inf if d.get("q_max") is None else float(d["q_max"]),
                   inflow_pulse=None if pulse is None else tuple(float(u) for u in pulse),
                   q_in_min=float(d.get("q_in_min", 0.0)),
                   q_in_max=math.inf if d.get("q_in_max") is None else float(d["q_in_max"]),
                   inlet_hold=float(d.get("inlet_hold", 0.0)))


PAPER_FD = Greenshields(v_f=40.0, rho_m=0.16)
DEMAND_FD = Greenshields(v_f=15.0, rho_m=0.16)
NGSIM_FD = ThreeParameter.from_units(1339.38, 16.53, 0.28, 800.0)

PRESETS: dict[str, Scenario] = {
    "paper-nominal": Scenario("paper-nominal", PAPER_FD, 0.12),
    "demand-high": Scenario("demand-high", DEMAND_FD, 0.100),
    "demand-medium": Scenario("demand-medium", DEMAND_FD, 0.110),
    "demand-low": Scenario("demand-low", DEMAND_FD, 0.120),
    "ngsim-calibrated": Scenario("ngsim-calibrated", NGSIM_FD, 0.32),
}


def scenario_names() -> list[str]:
    return list(PRESETS)


def get_scenario(name: str, ic: str | None = None, **overrides) -> Scenario:
    """A named preset, or a calibration-result JSON file (its FD and rho*), with overrides."""
    if name in PRESETS:
        sc = PRESETS[name]
    elif name.endswith(".json") and Path(name).is_file():
        sc = scenario_from_calibration(name)
    else:
        raise ValueError(f"unknown scenario {name!r}; allowed: {', '.join(PRESETS)}, or a calibration .json file")
    if ic is not None:
        sc = replace(sc, ic=InitialCondition(ic))
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return replace(sc, **overrides) if overrides else sc


def _positive_entry(path: Path, eq: dict, key: str, default: float, unit: str) -> float:
    """eq[key] as a positive finite number (default when the key is absent); refuses 0, negative,
    non-numeric or non-finite values naming the file and the key."""
    if key not in eq or eq[key] is None:
        return default
    val = eq[key]
    if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
        raise ValueError(f"{path}: equilibrium.{key} = {val!r} must be a positive number ({unit})")
    return float(val)


def scenario_from_calibration(path: str | Path) -> Scenario:
    """Scenario from a calibration result file (calibration/ writes it): FD, rho*, tau, L.

    The file's format_version must be the calibration tool's; tau (s) and L (m) default to 60 s and
    500 m only when absent, and are refused when present but not positive numbers."""
    from calibration.calibrate import load_calibration  # lazy: pandas and scipy.stats (1 s import) only when a calibration file is read  # noqa: PLC0415

    path = Path(path)
    fd, rho_star, d = load_calibration(path)
    eq = d.get("equilibrium") or {}
    if rho_star is None or not eq.get("rho_star"):
        raise ValueError(f"{path}: calibration file has no equilibrium rho_star; calibrate with --rho-star")
    return Scenario(path.stem, fd, rho_star, tau=_positive_entry(path, eq, "tau", 60.0, "s"),
                    L=_positive_entry(path, eq, "L", 500.0, "m"))
