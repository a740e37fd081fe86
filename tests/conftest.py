import json
import os
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # tests run from a checkout; the package is also installed editable
    sys.path.insert(0, str(ROOT))


def strict_json(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity (the --json outputs must be strict JSON)."""
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(f"not JSON: {c}")))


def study_toml(name: str, horizon: float, nx: int | None, sweep: str, axis: str, values: list,
               scenario: str = "paper-nominal", plant: str = "nonlinear") -> str:
    """A small study file: one scenario, IC, plant and controller (backstepping), one sweep."""
    grid = f"nx = {nx}\n" if nx is not None else ""
    return (f'[study]\nname = "{name}"\nhorizon = {horizon!r}\n{grid}\n[defaults]\nscenarios = ["{scenario}"]\n'
            f'ics = ["stop-and-go"]\nplants = ["{plant}"]\ncontrollers = ["backstepping"]\n\n'
            f'[[sweep]]\nname = "{sweep}"\n{axis} = {values!r}\n')


def pytest_configure(config):
    """Run costs recorded by the suite (cosim.costs) go to a file of the session, never the user's
    cache (module fixtures run SUMO before any test's own file is set)."""
    os.environ["COSIM_COSTS"] = str(Path(tempfile.mkdtemp(prefix="cosim-costs-")) / "run-costs.json")


@pytest.fixture(autouse=True)
def _own_cost_file(tmp_path_factory, monkeypatch):
    """Each test records run costs (cosim.costs) into a file of its own, not the user's cache: the plans
    a test prints do not depend on what ran before it."""
    monkeypatch.setenv("COSIM_COSTS", str(tmp_path_factory.mktemp("costs") / "run-costs.json"))
