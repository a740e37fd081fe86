"""Seed-to-seed spread of the realism ratios (docs/sumo.md, "The search", fifth search): for each named
candidate of a `bench/realism_search.py` log, per statistic the median, minimum and maximum of the ratio
SUMO / I-80 over the seeds logged, and on how many seeds it lies in [0.8, 1.25].

    PYTHONPATH=. .venv/bin/python bench/realism_spread.py [--log bench/realism_search_log.jsonl]
        [--names "preset sumo-ngsim,4L L1000 cc1 1.7"] [--json]

A candidate logged more than once for a seed counts once (its last entry).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cosim.sumo.realism import STAT_KEYS, seed_spread


def spread(entries: list[dict], names: list[str] | None = None) -> dict:
    """{name: {"seeds": [...], "all_in_range_seeds": n, stat: {"median", "min", "max", "in_range"}}} from log
    entries ({"cand": {"name"}, "seed", "ratios"}); names: only these (in this order), default every name.
    The statistics are ``cosim.sumo.realism.seed_spread``'s (what ``cosim sumo-realism --seeds`` prints)."""
    per: dict[str, dict[int, dict]] = {}
    for e in entries:
        per.setdefault(e["cand"]["name"], {})[int(e["seed"])] = e["ratios"]
    out = {}
    for name in names if names is not None else sorted(per):
        if name not in per:
            raise KeyError(name)
        seeds = sorted(per[name])
        out[name] = {"seeds": seeds, **seed_spread([per[name][s] for s in seeds])}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/realism_spread.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", default=str(Path(__file__).with_name("realism_search_log.jsonl")))
    ap.add_argument("--names", default=None, help="comma-separated candidate names (default: every name)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    p = Path(a.log)
    if not p.is_file():
        print(f"bench/realism_spread.py: error: --log {a.log}: no such file", file=sys.stderr)
        return 2
    entries = [json.loads(ln) for ln in p.read_text().splitlines() if ln.strip()]
    names = [n.strip() for n in a.names.split(",")] if a.names else None
    try:
        rep = spread(entries, names)
    except KeyError as e:
        print(f"bench/realism_spread.py: error: --names: no candidate {e.args[0]!r} in {a.log}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(rep))
        return 0
    for name, r in rep.items():
        print(f"{name} (seeds {r['seeds'][0]}-{r['seeds'][-1]}, {len(r['seeds'])}; all 8 in range on "
              f"{r['all_in_range_seeds']})")
        for k in STAT_KEYS:
            s = r[k]
            print(f"  {k:22s} median {s['median']:.2f}  range {s['min']:.2f}-{s['max']:.2f}  in range on "
                  f"{s['in_range']} of {len(r['seeds'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
