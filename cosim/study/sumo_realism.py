"""The realism study behind ``cosim sumo-realism``: the realism statistics (``cosim.sumo.realism``) of the
scenario's open loop against NGSIM I-80, for one seed or resumable over many seeds (realism.json rewritten
after every seed, its seeds reused by a rerun with the same plant, duration and I-80 statistics)."""

from __future__ import annotations

import concurrent.futures
import json
from pathlib import Path

from cosim.study.sumo_compare import plant_digest
from cosim.sumo.realism import (RATIO_KEYS, SEED_KEYS, STAT_KEYS, check_targets, in_range, median_ratios, ratios,
                                seed_spread, seed_summary, sumo_stats, target_confidence)
from models.jsonio import write_json


def write_realism(out: str | None, rep: dict) -> None:
    """OUT/realism.json (nothing without an out folder)."""
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        write_json(Path(out) / "realism.json", rep, indent=1)


def realism_one_seed(config, name: str, real: dict, seed: int, duration: float, out: str | None) -> dict:
    """One seed's report: the statistics of its open loop of ``duration`` s, their ratios to I-80's
    (``real``), the eight in [0.8, 1.25] and the targets; written to OUT/realism.json."""
    model = sumo_stats(config, seed=seed, T=duration)
    rep = {"scenario": name, "seed": seed, "duration_s": duration, "ratios": ratios(model, real),
           "i80": real, "sumo": model}
    rep["all_within_20pct"] = all(in_range(rep["ratios"][k]) for k in STAT_KEYS)
    rep.update(check_targets(rep["ratios"], model))
    write_realism(out, rep)
    return rep


def kept_seeds(path: Path | None, plant: dict, duration: float, real: dict, seeds: list[int]) -> dict[int, dict]:
    """The per-seed rows of an earlier realism.json that a rerun reuses: those of the wanted seeds, when
    it holds the same plant configuration, duration, I-80 statistics and statistic keys ({} otherwise)."""
    if path is None or not path.exists():
        return {}
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        old = {}
    if (old.get("plant") == plant and old.get("duration_s") == duration and old.get("i80") == real
            and old.get("statistics") == list(SEED_KEYS)):
        return {p["seed"]: p for p in old.get("per_seed", []) if p.get("seed") in seeds}
    return {}


def seeds_report(name: str, per: dict[int, dict], seeds: list[int], duration: float, real: dict, plant: dict) -> dict:
    """The many-seed report of the seeds done so far (per: seed -> its row): per statistic the median of
    the seeds' ratios with its 95 % bootstrap interval, their range and the seeds in [0.8, 1.25]
    (``spread``), the medians of the SUMO statistics, the targets and where each ratio target's interval
    lies (``target_confidence``), the rows themselves, and whether every seed is done."""
    rows = [per[k] for k in sorted(per)]
    spread = seed_spread([p["ratios"] for p in rows])
    med = median_ratios([p["ratios"] for p in rows])
    sumo = seed_summary([p["sumo"] for p in rows])
    return {"scenario": name, "seeds": [p["seed"] for p in rows], "duration_s": duration, "ratios": med,
            "all_within_20pct": all(in_range(med[k]) for k in STAT_KEYS),
            "seeds_all_within_20pct": spread["all_in_range_seeds"], **check_targets(med, sumo),
            "target_confidence": target_confidence(spread),
            "spread": {k: spread[k] for k in RATIO_KEYS}, "sumo": sumo, "per_seed": rows, "i80": real,
            "plant": plant, "statistics": list(SEED_KEYS), "complete": len(rows) == len(seeds)}


def realism_seeds(config, name: str, real: dict, seeds: list[int], duration: float, workers: int,
                  out: str | None) -> dict:
    """Each seed's ratios and their spread over the seeds (``seeds_report``); ``workers`` seeds at a time
    (each open loop in its own process). OUT/realism.json is rewritten after every seed; a rerun with the
    same out folder, plant configuration (``plant_digest``, as sumo-compare reuses its cases), duration and
    I-80 statistics reuses the seeds it holds (``kept_seeds``). Ctrl-C: KeyboardInterrupt saying what was
    kept."""
    plant = plant_digest(config)
    path = Path(out) / "realism.json" if out else None
    per = kept_seeds(path, plant, duration, real, seeds)
    rep: dict = {}

    def publish() -> None:
        nonlocal rep
        rep = seeds_report(name, per, seeds, duration, real, plant)
        write_realism(out, rep)

    todo = [sd for sd in seeds if sd not in per]
    if per:  # the kept seeds (the report rewritten for this seed list)
        publish()
    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as ex:  # each sumo_stats runs SUMO in a child
        futs = {ex.submit(sumo_stats, config, seed=sd, T=duration): sd for sd in todo}
        try:
            for fut in concurrent.futures.as_completed(futs):
                sd, model = futs[fut], fut.result()
                per[sd] = {"seed": sd, "ratios": ratios(model, real), "sumo": {k: model[k] for k in SEED_KEYS}}
                publish()
        except KeyboardInterrupt:
            for f in futs:
                f.cancel()
            kept = f"{len(per)} of {len(seeds)} seeds kept in {path}" if path else \
                f"{len(per)} of {len(seeds)} seeds were done (nothing kept: no --out)"
            raise KeyboardInterrupt(f"interrupted; {kept}") from None
    return rep
