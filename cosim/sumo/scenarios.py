"""SUMO scenarios as data: one JSON preset per scenario in ``cosim/sumo/presets/``.

A preset file holds ``{"name", "description", "config": SumoPlantConfig.to_dict(), "calibration":
file name of the scenario's design-model calibration (beside the preset)}``; a variant of another scenario
holds ``"base"`` (a preset name, or a scenario file, relative to this one) and ``"overrides"`` (the config
entries that differ, merged into the base's config object by object) instead of ``"config"``, and
inherits the base's ``drivers`` provenance. ``load_sumo_scenario``
accepts a preset name (``sumo-ngsim-idm-hier``, the default: drivers drawn from the population estimated on I-80
leader-follower pairs; ``sumo-ngsim-idm``; ``sumo-ngsim-idm-hov``; ``sumo-ngsim-i80``;
``sumo-ngsim-4l``; ``sumo-ngsim-4l-dense``; ``sumo-ngsim``; ``sumo-strong-waves``; ``-vsl`` and ``-gantries`` variants) or the path of such a file and returns the plant config;
``scenario_calibration`` names its calibration file.
"""

from __future__ import annotations

import json
from pathlib import Path

from models.jsonio import write_json

from .config import SumoPlantConfig

PRESETS = Path(__file__).with_name("presets")
# IDM drivers drawn for every run from the population estimated hierarchically on I-80 leader-follower pairs; at
# the median over 20 seeds every realism target met on seeds 0-19, 200-219 and 300-339 (docs/results.md)
DEFAULT_SCENARIO = "sumo-ngsim-idm-hier"
# beside a preset: its design calibration (NAME_calibration.json) and, for a preset chosen by a search, the
# search's provenance (NAME_search.json: what was varied, the seeds, the chosen candidate's ratios)
COMPANION_SUFFIXES = ("_calibration", "_search")


def scenario_names() -> list[str]:
    return sorted(p.stem for p in PRESETS.glob("*.json") if not p.stem.endswith(COMPANION_SUFFIXES))


def scenario_file(name_or_path: str | Path) -> Path:
    """The preset file of a scenario name, or the given path; ValueError (one line) if neither."""
    text = str(name_or_path)
    p = PRESETS / f"{text}.json"
    if p.is_file():
        return p
    q = Path(text)
    if text.endswith(".json") and q.is_file():
        return q
    raise ValueError(f"--scenario {text!r}: not a preset ({', '.join(scenario_names())}) nor a scenario .json file")


def read_scenario(name_or_path: str | Path, _seen: tuple[str, ...] = ()) -> dict:
    """The scenario's JSON with its full ``config`` (a variant's base merged with its overrides), its
    ``name`` (default: the file's stem) and ``path``."""
    path = scenario_file(name_or_path)
    try:
        d = json.loads(path.read_text())
        if not isinstance(d, dict):
            raise ValueError("not a JSON object")
        if "base" in d:
            d = _with_base(d, path, _seen)
        if "config" not in d:
            raise ValueError("no 'config' object (nor 'base' and 'overrides')")
    except (OSError, ValueError) as e:
        raise ValueError(f"--scenario {str(name_or_path)!r}: unreadable scenario file {path}: {e}") from e
    d.setdefault("name", path.stem)
    d["path"] = str(path)
    return d


def _with_base(d: dict, path: Path, seen: tuple[str, ...]) -> dict:
    if "config" in d:
        raise ValueError("give either 'config' or 'base' with 'overrides', not both")
    if str(path) in seen:
        raise ValueError(f"'base' chain loops: {' -> '.join([*seen, str(path)])}")
    ref = str(d["base"])
    local = path.parent / ref
    base = read_scenario(local if ref.endswith(".json") and local.is_file() else ref, (*seen, str(path)))
    over = d.get("overrides", {})
    if not isinstance(over, dict):
        raise ValueError("'overrides' must be an object of config entries")
    out = {k: v for k, v in d.items() if k not in ("base", "overrides")}
    out["config"] = _merge(base["config"], over, "overrides")
    if "drivers" in base:
        out.setdefault("drivers", base["drivers"])
    out["base"] = base["name"]
    return out


def _merge(base: dict, over: dict, where: str) -> dict:
    """base with over's entries: objects merged key by key, anything else replaced (unknown keys are
    refused by ``SumoPlantConfig.from_dict``, naming them)."""
    out = dict(base)
    for k, v in over.items():
        old = base.get(k)
        out[k] = _merge(old, v, f"{where}.{k}") if isinstance(v, dict) and isinstance(old, dict) else v
    return out


def load_sumo_scenario(name_or_path: str | Path = DEFAULT_SCENARIO) -> SumoPlantConfig:
    """The plant config of a scenario (preset name or preset file)."""
    d = read_scenario(name_or_path)
    try:
        return SumoPlantConfig.from_dict(d["config"])
    except (TypeError, ValueError) as e:
        raise ValueError(f"--scenario {str(name_or_path)!r}: invalid config: {e}") from e


def scenario_name(name_or_path: str | Path) -> str:
    return str(read_scenario(name_or_path)["name"])


def scenario_calibration(name_or_path: str | Path = DEFAULT_SCENARIO) -> Path:
    """The design-model calibration JSON of a scenario (beside its preset file)."""
    d = read_scenario(name_or_path)
    return Path(d["path"]).with_name(d.get("calibration") or f"{d['name']}_calibration.json")


def write_scenario(path: str | Path, name: str, config: SumoPlantConfig, description: str = "") -> Path:
    path = Path(path)
    d = {"name": name, "description": description, "calibration": f"{name}_calibration.json",
         "config": config.to_dict()}
    write_json(path, d, indent=1)
    return path
