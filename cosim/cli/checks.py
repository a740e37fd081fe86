"""Checks shared by the command-line modules (a leaf: it imports no other cli module)."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path


def check_out_dir(path: str, option: str = "--out") -> None:
    """Refuse an output folder that is a file or cannot be created or written, before any work.

    Leaves nothing behind: folders created for the probe are removed again."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option} {path}: exists and is not a directory")
    created = []
    try:
        missing = [q for q in [p, *p.parents] if not q.exists()]
        for q in reversed(missing):
            q.mkdir()
            created.append(q)
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as e:
        raise ValueError(f"{option} {path}: cannot write there ({e.strerror or e})") from None
    finally:
        for q in reversed(created):
            with contextlib.suppress(OSError):
                q.rmdir()
