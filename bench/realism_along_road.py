"""How the waves change along the segment: the realism statistics of each measuring spot on its own, as
ratios SUMO / I-80, medians over seeds. `cosim sumo-realism` checks the median over the spots
(``cosim.sumo.realism.SUMO_SPOTS``: 60 m windows centred at 0.3, 0.5 and 0.7 of the segment, the on-ramp
merge and the bottleneck at its downstream end); this shows what each spot contributes, i.e. which
statistics grow as the waves travel upstream and which are set where they start.

    PYTHONPATH=. python bench/realism_along_road.py [--scenario NAME] [--seeds 0-19] [--workers 2]
        [--out FILE.json] [--json]

Every seed is the open loop `cosim sumo-realism` runs (``sumo_stats``, each in its own process). --out:
the report, rewritten after every seed; a rerun with the same file reuses its seeds as `cosim
sumo-realism` does (same plant, duration, I-80 statistics and statistic keys).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import math
import sys
from pathlib import Path

import numpy as np

from cosim.study.seed_sets import parse_seeds
from cosim.study.sumo_compare import plant_digest
from cosim.study.sumo_realism import kept_seeds
from cosim.sumo.realism import RATIO_KEYS, SEED_KEYS, SUMO_DURATION, SUMO_SPOTS, i80_stats, ratios, sumo_stats
from cosim.sumo.scenarios import DEFAULT_SCENARIO, load_sumo_scenario
from models.jsonio import dumps, write_json

PROG = "bench/realism_along_road.py"


def spot_ratios(spots: list[dict], real: dict) -> list[dict]:
    """Each spot's statistics (``sumo_stats(...)["spots"]``) as ratios to I-80's (``ratios``)."""
    return [ratios(s, real) for s in spots]


def along_road(rows: list[dict], spots=SUMO_SPOTS, segment_length: float = 1000.0) -> dict:
    """Per statistic, the median over the seeds of each spot's ratio (nan where no seed defines it), the
    spots' positions and their distance upstream of the segment's end. rows: one per seed, ``spots``
    holding that seed's per-spot ratio dicts."""
    med = {}
    for k in RATIO_KEYS:
        col = np.array([[math.nan if r.get(k) is None else r[k] for r in row["spots"]] for row in rows], dtype=float)
        med[k] = [float(np.nanmedian(c)) if np.isfinite(c).any() else math.nan for c in col.T]
    x = [s * segment_length for s in spots]
    return {"spots": list(spots), "x_m": x, "upstream_of_end_m": [segment_length - v for v in x],
            "seeds": [row["seed"] for row in rows], "median_ratio": med}


def run(name: str, seeds: list[int], workers: int, out: Path | None) -> dict:
    """The report of ``name`` over ``seeds`` (``along_road`` plus the per-seed rows and the plant)."""
    config = load_sumo_scenario(name)
    plant, real = plant_digest(config), i80_stats()
    per = kept_seeds(out, plant, SUMO_DURATION, real, seeds)  # cosim sumo-realism's rule: same plant, I-80 and keys

    def report() -> dict:
        rows = [per[s] for s in sorted(per)]
        rep = {"scenario": name, **along_road(rows, SUMO_SPOTS, config.network.segment_length),
               "complete": len(rows) == len(seeds), "per_seed": rows, "plant": plant, "duration_s": SUMO_DURATION,
               "i80": real, "statistics": list(SEED_KEYS)}
        if out is not None:
            write_json(out, rep, indent=1)
        return rep

    rep = report() if per else {}
    todo = [s for s in seeds if s not in per]
    with concurrent.futures.ThreadPoolExecutor(max_workers=workers) as ex:  # sumo_stats runs SUMO in a child
        futs = {ex.submit(sumo_stats, config, seed=s): s for s in todo}
        try:
            for f in concurrent.futures.as_completed(futs):
                s = futs[f]
                per[s] = {"seed": s, "spots": spot_ratios(f.result()["spots"], real)}
                print(f"{PROG}: seed {s} done ({len(per)} of {len(seeds)})", file=sys.stderr, flush=True)
                rep = report()
        except KeyboardInterrupt:
            for f in futs:
                f.cancel()
            kept = f"kept in {out}" if out else "nothing kept: no --out"
            raise KeyboardInterrupt(f"interrupted; {len(per)} of {len(seeds)} seeds done, {kept}") from None
    return rep or report()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=DEFAULT_SCENARIO, help=f"SUMO scenario (default {DEFAULT_SCENARIO})")
    ap.add_argument("--seeds", default="0-19", help="seeds, ranges and lists (default 0-19)")
    ap.add_argument("--workers", type=int, default=2, help="SUMO processes at a time (default 2)")
    ap.add_argument("--out", type=Path, default=None, help="report file, rewritten after every seed")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    try:
        seeds = parse_seeds(a.seeds)
        if not 1 <= a.workers <= 64:
            raise ValueError(f"--workers {a.workers}: between 1 and 64")
        if a.out is not None and a.out.is_dir():
            raise ValueError(f"--out {a.out}: is a directory (give a file)")
        load_sumo_scenario(a.scenario)
        rep = run(a.scenario, seeds, a.workers, a.out)
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        print(f"{PROG}: {e}", file=sys.stderr)
        return 130
    if a.json:
        print(dumps({k: v for k, v in rep.items() if k != "per_seed"}))
        return 0
    print(f"{a.scenario}: median over {len(rep['seeds'])} seeds of each spot's ratio SUMO / I-80")
    print(f"  {'statistic':26s}" + "".join(f"{f'{d:g} m up':>12s}" for d in rep["upstream_of_end_m"]))
    for k, v in rep["median_ratio"].items():
        print(f"  {k:26s}" + "".join(f"{x:12.3f}" for x in v))
    return 0


if __name__ == "__main__":
    sys.exit(main())
