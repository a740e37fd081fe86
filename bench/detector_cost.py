"""What SUMO's cell detectors cost SUMO itself (issue 10, part 4), measured on one configuration.

    PYTHONPATH=. .venv/bin/python bench/detector_cost.py [--T 900] [--repeat 2] [--json]

One closed loop of exact backstepping on the default scenario with ``SensingParams.source =
"detectors"`` writes its configuration and the meter's signal; then the SUMO binary replays that
signal (the same simulation) with: no cell detectors; the cell detectors (e2 per lane and cell, the
flush detectors and the front loops, at --precision 6, as the plant runs them); the same at SUMO's
default precision; with the jam detection switched off (speedThreshold 0); without the flush
detectors; and, instead of the cells, e1 loops (interval counts) or instantaneous loops at every cell
boundary of every lane. CPU seconds of each SUMO run (child processes).
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import shutil
import subprocess
import tempfile
from dataclasses import replace
from pathlib import Path

from cosim.study.sumo_compare import plant_config, run_case
from cosim.sumo.metering import write_signal_replay
from sumo_net.network import find_binary


def _child_cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


def measure(T: float = 900.0, repeat: int = 2) -> dict:
    d = Path(tempfile.mkdtemp(prefix="detector_cost_"))
    sens = replace(plant_config().sensing, source="detectors")
    r = run_case("backstepping", 1, T=T, out_dir=str(d), plant={"vehicles": "sensed", "sensing": sens})
    horizon = r.meta["config"]["warmup"] + T
    replay = write_signal_replay(d / "replay.add.xml", r.extras["signal_t"], r.extras["signal_state"], horizon + 1.0)
    added = re.search(r'<additional-files value="([^"]*)"', (d / "run.sumocfg").read_text()).group(1).split(",")
    base = [a for a in added if not a.endswith("cells.add.xml")]
    cells = (d / "cells.add.xml").read_text()
    (d / "nojam.add.xml").write_text(cells.replace('file=', 'speedThreshold="0" file='))
    (d / "noflush.add.xml").write_text("\n".join(ln for ln in cells.splitlines() if 'id="flush_' not in ln))
    # for comparison: e1 loops at every cell boundary of every lane (interval counts only: not Edie's totals),
    # and instantaneous loops there (one output line per vehicle event)
    net = plant_config().network
    n_b = int(round(net.segment_length / sens.dx)) + 1
    loops = [f'    <inductionLoop id="b_{i}_{j}" lane="seg_{i}" pos="{j * sens.dx:.3f}" period="10" '
             f'file="{d / "boundaries.xml"}" friendlyPos="true"/>' for i in range(net.lanes) for j in range(n_b)]
    (d / "boundaries.add.xml").write_text("<additional>\n" + "\n".join(loops) + "\n</additional>\n")
    inst = [f'    <instantInductionLoop id="ib_{i}_{j}" lane="seg_{i}" pos="{j * sens.dx:.3f}" '
            f'file="{d / "instant.xml"}" friendlyPos="true"/>' for i in range(net.lanes) for j in range(n_b)]
    (d / "instant.add.xml").write_text("<additional>\n" + "\n".join(inst) + "\n</additional>\n")

    def run(extra: list[Path], args: tuple[str, ...] = ()) -> float:
        k = _child_cpu()
        subprocess.run([find_binary("sumo"), "-c", str(d / "run.sumocfg"), "--end", f"{horizon:g}", "--additional-files",
                        ",".join([*base, *map(str, extra), str(replay)]), *args], check=True, capture_output=True)
        return _child_cpu() - k

    variants = {"no_cell_detectors": ([], ()), "cell_detectors": ([d / "cells.add.xml"], ("--precision", "6")),
                "cell_detectors_precision_2": ([d / "cells.add.xml"], ()),
                "no_jam_detection": ([d / "nojam.add.xml"], ("--precision", "6")),
                "no_flush_detectors": ([d / "noflush.add.xml"], ("--precision", "6")),
                "boundary_e1_loops_instead": ([d / "boundaries.add.xml"], ()),
                "boundary_instant_loops_instead": ([d / "instant.add.xml"], ())}
    cpu = {k: [] for k in variants}
    for _ in range(repeat):
        for k, (extra, args) in variants.items():
            cpu[k].append(run(extra, args))
    size = (d / "instant.xml").stat().st_size if (d / "instant.xml").is_file() else 0
    shutil.rmtree(d, ignore_errors=True)  # SUMO's outputs (the instantaneous loops' alone: about 40 MB)
    return {"T_s": T, "horizon_s": horizon, "cells": int(cells.count("<laneAreaDetector")),
            "boundary_loops": len(loops), "instant_output_bytes": size,
            "sumo_cpu_s": cpu, "closed_loop_wall_s": r.summary["wall_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench/detector_cost.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--T", type=float, default=900.0, help="controlled time after the warm-up (s, default 900)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    print(json.dumps(measure(a.T, a.repeat), indent=None if a.json else 1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
