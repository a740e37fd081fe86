"""Two controllers of one ``cosim sumo-compare`` folder paired against each other instead of against the
fixed-rate meter (docs/results.md, "Speed limits along the segment": a feedback law against the static
limit it holds).

    PYTHONPATH=. python bench/paired_between.py OUT --controller cascade-backstepping --baseline fixed-limits [--json]

OUT/runs/<controller>_seed<seed>/case.json of both on the same seeds; the paired table's statistics
(``cosim.study.paired.paired_table``: % of the baseline's value, mean with the 95 % t interval, n.s. where
it holds 0, the tail of the lower-is-better figures) for every figure of the sumo-compare table.
"""

import argparse
import json
import sys
from pathlib import Path

from bench.worst_seeds import case_rows
from cosim.study.paired import PAIRED_METRICS, PairingError, format_paired, paired_table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--controller", required=True)
    ap.add_argument("--baseline", required=True)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rows = case_rows(a.out, [a.controller, a.baseline])
    try:
        table = paired_table(rows, [a.baseline, a.controller], baseline=a.baseline)
    except PairingError as e:
        print(f"{a.out}: {e}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps({"baseline": a.baseline, "paired": table}, indent=1))
    else:
        print(f"{a.controller} against {a.baseline}, {len(rows) // 2} seeds:")
        print(format_paired(table, tuple(PAIRED_METRICS)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
