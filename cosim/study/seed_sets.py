"""The named seed sets of the evaluation protocol (docs/sumo.md, "Evaluation protocol"), and seed lists
as the commands take them (``parse_seeds``: "1-20", "1,3,7").

A design (controller, gains, knobs) is chosen and tuned on the development seeds; once it is frozen, its
headline is reported once on the evaluation seeds, which no tuning has seen. A report names the set it
ran on: ``seed_set_name`` gives "development" or "evaluation" for a seed list that is exactly one of the
sets (in any order), "custom" for any other list.
"""

from __future__ import annotations

from collections.abc import Iterable

MAX_SEED = 2**31 - 1  # SUMO's --seed is a 32-bit integer
MAX_SEEDS = 10000  # seeds one command accepts (each is a SUMO run per controller)
SEED_SETS: dict[str, range] = {"development": range(1, 21), "evaluation": range(1001, 1041)}
CUSTOM = "custom"


def seed_set(name: str) -> list[int]:
    """The seeds of a named set; ValueError (one line naming --seed-set) for an unknown name."""
    if name not in SEED_SETS:
        raise ValueError(f"--seed-set {name!r}: unknown seed set; allowed: {', '.join(SEED_SETS)}")
    return list(SEED_SETS[name])


def seed_set_name(seeds: Iterable[int]) -> str:
    """The name of the set whose seeds are exactly these (order aside), else "custom"."""
    have = sorted(int(s) for s in seeds)
    for name, seeds_of in SEED_SETS.items():
        if have == list(seeds_of):
            return name
    return CUSTOM


def parse_seeds(text: str) -> list[int]:
    """Seeds from ranges and lists ('1-20', '1,3,7', '1-5,9'); one line naming --seeds on bad input."""
    bad = ValueError(f"--seeds {text!r}: need distinct integers in [0, {MAX_SEED}] as ranges and lists, "
                     "e.g. 1-20 or 1,3,7 or 1-5,9")
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            raise bad
        a, sep, b = part.partition("-")
        try:
            lo = int(a)
            hi = int(b) if sep else lo
        except ValueError:
            raise bad from None
        if hi < lo:
            raise ValueError(f"--seeds range {part!r} is empty (write it low-high, e.g. 1-20)")
        if lo < 0 or hi > MAX_SEED:
            raise bad
        if hi - lo + 1 + len(out) > MAX_SEEDS:
            raise ValueError(f"--seeds {text!r}: more than {MAX_SEEDS} seeds")
        out += list(range(lo, hi + 1))
    if not out or any(s < 0 for s in out) or len(set(out)) != len(out):
        raise bad
    return out
