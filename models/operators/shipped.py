"""The operators the project ships: controller name -> checkpoint file in models/weights (no torch here,
so the controller registry can list what is installed without importing it)."""

from __future__ import annotations

from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
SHIPPED = {"no-kernels": "no_kernels", "pino-kernels": "pino_kernels", "pinn-kernels": "pinn_kernels",
           "no-control-paper": "no_control_paper", "no-control-feedback": "no_control_feedback"}


def shipped_path(name: str) -> Path:
    """models/weights/<file>.pt of a shipped operator name (KeyError for other names)."""
    return WEIGHTS_DIR / f"{SHIPPED[name]}.pt"
