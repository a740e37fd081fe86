"""Running a bench/ tool as a user runs it (tests/ is on sys.path when pytest collects them)."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_tool(name: str, *args: str) -> tuple[int, str, str]:
    """bench/NAME.py with ``args``, from the repository root: (exit status, stdout, stderr)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, str(ROOT / "bench" / f"{name}.py"), *args], capture_output=True,
                       text=True, env=env, cwd=ROOT, timeout=120)
    return p.returncode, p.stdout, p.stderr
