import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # tests run from a checkout; the package is also installed editable
    sys.path.insert(0, str(ROOT))
