"""Skip marks shared by the SUMO tests (tests/ is on sys.path when pytest collects them)."""

import pytest

from sumo_net.network import find_binary


def netconvert_available() -> bool:
    try:
        find_binary("netconvert")
        return True
    except FileNotFoundError:
        return False


needs_sumo = pytest.mark.skipif(not netconvert_available(), reason="SUMO binaries (eclipse-sumo wheel) not installed")
