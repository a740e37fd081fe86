"""The numerical core imports without torch, libsumo, matplotlib or dask."""

import subprocess
import sys

BLOCK = """
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'torch', 'libsumo', 'traci', 'matplotlib', 'dask', 'distributed', 'sumolib'}:
            raise ImportError('blocked ' + name)
sys.meta_path.insert(0, Block())
"""


def test_core_imports_without_heavy_packages():
    code = BLOCK + """
import models, models.fd, models.arz, models.linear, models.kernels, models.control
import cosim.scenarios, cosim.simulate, cosim.controllers, cosim.metrics
from cosim.simulate import simulate
from cosim.scenarios import get_scenario
from cosim.controllers import make_controller
sc = get_scenario('paper-nominal', T=10.0)
simulate(sc, make_controller('backstepping', sc))
print('ok')
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "ok"
