"""How the SUMO plants' acceleration std comes with their wave amplitude: over every measured plant, the
ratio SUMO / I-80 of the speed std (per cell, over time: the waves' depth) divided by that of the
acceleration std (speed differences over 1 s), and what that leaves of the acceleration-std band once the
speed std must stay inside its own.

    PYTHONPATH=. python bench/realism_coupling.py [FILE.json ...] [--json]

Default files: bench/results/realism-*.json. A file is a `cosim sumo-realism --json` report (one plant) or
holds a list `probes` of such plants (each with its `ratios`); plants without both ratios are skipped, and
a plant in several files (the same ratios) counts once.
"Waves in band": the plants whose slow share and wave period lie in [0.85, 1.18] of I-80's. The
acceleration std a plant may reach with the speed std at most 1.18 is 1.18 / (speed-std ratio /
acceleration-std ratio).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

PROG = "bench/realism_coupling.py"
RESULTS = Path(__file__).resolve().parent / "results"
BAND = (0.85, 1.18)


def plants(path: Path) -> list[dict]:
    """The plants of one result file: name, acceleration-std and speed-std ratios, slow share, period."""
    rep = json.loads(path.read_text())
    entries = [(path.stem, rep)] if "ratios" in rep else [
        (f"{path.stem}: {p.get('drivers') or p.get('plant') or i}{' (' + p['changed'] + ')' if p.get('changed') else ''}", p)
        for i, p in enumerate(rep.get("probes", []))]
    out = []
    for name, e in entries:
        r = e.get("ratios") or {}
        acc, spd = r.get("acc_std_m_s2"), r.get("speed_std_kmh")
        if acc and spd:
            out.append({"plant": name, "acc_std": acc, "speed_std": spd, "quotient": spd / acc,
                        "slow_share": r.get("slow_share"), "period": r.get("period_s")})
    return out


def _summary(rows: list[dict]) -> dict | None:
    if not rows:
        return None
    q = sorted(r["quotient"] for r in rows)
    med = statistics.median(q)
    return {"plants": len(rows), "quotient_median": med, "quotient_min": q[0], "quotient_max": q[-1],
            "acc_std_reachable_at_median": BAND[1] / med}


def distinct(rows: list[dict]) -> list[dict]:
    """One row per plant: a plant reported in several files (the same ratios) counts once, under its first name."""
    seen, out = set(), []
    for r in rows:
        key = tuple(round(r[k], 9) if r[k] is not None else None for k in ("acc_std", "speed_std", "slow_share", "period"))
        if key not in seen:
            seen.add(key)
            out.append(r)
    return out


def coupling(rows: list[dict]) -> dict:
    rows = distinct(rows)
    waves = [r for r in rows if all(r[k] is not None and BAND[0] <= r[k] <= BAND[1] for k in ("slow_share", "period"))]
    return {"all": _summary(rows), "waves_in_band": _summary(waves), "plants": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0])
    ap.add_argument("files", nargs="*", help="result files (default: bench/results/realism-*.json)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    files = [Path(f) for f in a.files] or sorted(RESULTS.glob("realism-*.json"))
    rows = []
    for f in files:
        try:
            rows += plants(f)
        except (OSError, ValueError, AttributeError) as e:
            print(f"{PROG}: error: {f}: not a realism result file ({type(e).__name__})", file=sys.stderr)
            return 2
    rep = coupling(rows)
    rows = rep["plants"]
    if a.json:
        print(json.dumps(rep))
        return 0
    print(f"{'plant':90s} {'acc std':>7s} {'speed std':>9s} {'quotient':>8s} {'slow share':>10s} {'period':>6s}")
    for r in sorted(rows, key=lambda r: r["acc_std"]):
        print(f"{r['plant'][:90]:90s} {r['acc_std']:7.3f} {r['speed_std']:9.3f} {r['quotient']:8.2f} "
              f"{r['slow_share'] or float('nan'):10.2f} {r['period'] or float('nan'):6.2f}")
    for key, label in (("all", "every plant"), ("waves_in_band", "slow share and period in [0.85, 1.18]")):
        s = rep[key]
        if s:
            print(f"{label}: {s['plants']} plants, speed-std ratio / acceleration-std ratio median {s['quotient_median']:.2f} "
                  f"(range {s['quotient_min']:.2f}-{s['quotient_max']:.2f}); with the speed std at most {BAND[1]:g} the "
                  f"acceleration std reaches {s['acc_std_reachable_at_median']:.2f} at the median")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
