"""The fixed-rate meter's stop-and-go on the default scenario at several W99 cc2 values: one open-loop
run per value (the same seed), speed std, waves per cell and wave amplitude on the segment. Used to pick
the wave-strength axis of the frontier map on sumo-ngsim (docs/sumo.md).

    python -m bench.experiments.cc2_waves --cc2 4,6,7,8,12 --seed 1 --duration 900
"""

from __future__ import annotations

import argparse
import sys
import time

from cosim.study.sumo_compare import run_case


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cc2", default="4,6,7,8,12", help="comma-separated cc2 values (m), each in [0.5, 30]")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=900.0, help="controlled horizon after the warm-up (s, 30-7200)")
    a = ap.parse_args(argv)
    try:
        values = [float(v) for v in a.cc2.split(",")]
    except ValueError:
        print(f"--cc2 {a.cc2!r}: must be comma-separated numbers (m)", file=sys.stderr)
        return 2
    if not all(0.5 <= v <= 30.0 for v in values):
        print(f"--cc2 {a.cc2!r}: every value must be in [0.5, 30] m", file=sys.stderr)
        return 2
    if not (30.0 <= a.duration <= 7200.0 and a.duration % 30.0 == 0):
        print(f"--duration {a.duration:g}: must be a multiple of 30 s in [30, 7200]", file=sys.stderr)
        return 2

    print("| cc2 (m) | speed std (km/h) | waves/cell | wave amplitude (km/h) | wall (s) |")
    print("|---|---|---|---|---|")
    for cc2 in values:
        t0 = time.perf_counter()
        s = run_case("open-loop", a.seed, T=a.duration, dt=30.0,
                     plant={"cc2": cc2, "vehicles": "all"}).summary
        print(f"| {cc2:g} | {3.6 * s['speed_std']:.2f} | {s['waves_per_cell']:.3g} | {s['wave_amplitude_kmh']:.1f} "
              f"| {time.perf_counter() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
