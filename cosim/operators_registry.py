"""Operator-based controllers (neural operators). Filled in by the operators work (issue 3)."""

OPERATOR_CONTROLLERS: tuple[str, ...] = ()


def make_operator_controller(name, sc, **options):  # pragma: no cover - placeholder registry
    raise ValueError(f"unknown operator controller {name!r}")
