"""A small SUMO configuration (.sumocfg) writer.

The configuration fixes the seed (``--seed``), the step length, the time window and the outputs:
tripinfo with SUMO's emissions device on every vehicle (``device.emissions.probability = 1``: per-
vehicle fuel and CO2/NOx/PMx totals by SUMO's HBEFA model), a summary file, and optionally FCD
(floating car data: every vehicle's position and speed each step; large).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr


@dataclass(frozen=True)
class SumoConfig:
    """Run settings (times in s).

    step_length: SUMO step (s); the Krauss model's dawdling is applied per step.
    time_to_teleport: SUMO's jam teleport time (s); -1 disables teleporting.
    fcd: write an FCD output (every vehicle every step).
    emissions: equip all vehicles with SUMO's emissions device (fuel and CO2 in tripinfo).
    """

    seed: int = 0
    step_length: float = 0.5
    begin: float = 0.0
    end: float = 3600.0
    time_to_teleport: float = 600.0
    fcd: bool = False
    emissions: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (math.isfinite(self.step_length) and 0 < self.step_length <= 1.0):
            raise ValueError(f"step_length must be in (0, 1] s, got {self.step_length!r}")
        if not self.end > self.begin:
            raise ValueError(f"end ({self.end}) must be after begin ({self.begin})")

    def to_dict(self) -> dict:
        return asdict(self)


def write_sumocfg(
    path: Path | str,
    net_file: Path | str,
    route_files: list[Path | str],
    config: SumoConfig,
    additional_files: list[Path | str] = (),
    output_dir: Path | str | None = None,
) -> Path:
    """Write a .sumocfg referencing the given files; outputs go to ``output_dir`` (default: beside it).

    Output names: tripinfo.xml, summary.xml, and fcd.xml when ``config.fcd``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    out = Path(output_dir) if output_dir is not None else path.parent
    out.mkdir(parents=True, exist_ok=True)

    def opt(name: str, value) -> str:
        if isinstance(value, bool):
            value = "true" if value else "false"
        return f"        <{name} value={quoteattr(str(value))}/>"

    inputs = [opt("net-file", Path(net_file).resolve()), opt("route-files", ",".join(str(Path(r).resolve()) for r in route_files))]
    if additional_files:
        inputs.append(opt("additional-files", ",".join(str(Path(a).resolve()) for a in additional_files)))
    outputs = [
        opt("tripinfo-output", (out / "tripinfo.xml").resolve()),
        opt("summary-output", (out / "summary.xml").resolve()),
    ]
    if config.fcd:
        outputs.append(opt("fcd-output", (out / "fcd.xml").resolve()))
    time = [opt("begin", config.begin), opt("end", config.end), opt("step-length", config.step_length)]
    # Euler position update even where a vType acts less often than every step (SUMO would switch to the
    # ballistic update then): the update the driver calibration's models were fitted with.
    processing = [opt("time-to-teleport", config.time_to_teleport), opt("collision.action", "warn"),
                  opt("step-method.ballistic", False)]
    random = [opt("seed", config.seed)]
    devices = [opt("device.emissions.probability", 1.0)] if config.emissions else []
    report = [opt("no-step-log", True), opt("no-warnings", True), opt("duration-log.disable", True)]
    sections = [
        ("input", inputs),
        ("output", outputs),
        ("time", time),
        ("processing", processing),
        ("random_number", random),
        ("emissions", devices),
        ("report", report),
    ]
    body = []
    for name, rows in sections:
        if rows:
            body.append(f"    <{name}>")
            body += rows
            body.append(f"    </{name}>")
    path.write_text('<?xml version="1.0" encoding="UTF-8"?>\n<configuration>\n' + "\n".join(body) + "\n</configuration>\n")
    return path
