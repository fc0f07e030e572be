"""The compose fleet's tests: containers on a network of their own, faults between them.

They need a Docker engine and the images (`make compose-test` builds them, then runs
these with SHOAL_COMPOSE_TESTS=1); under plain `make test` they are skipped, and say so.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "docker"))

ENABLED = os.environ.get("SHOAL_COMPOSE_TESTS") == "1"


def pytest_collection_modifyitems(config, items):
    if ENABLED:
        return
    skip = pytest.mark.skip(reason="compose fleet tests: run `make compose-test` (needs Docker)")
    here = Path(__file__).resolve().parent
    for item in items:
        if here in Path(item.fspath).resolve().parents:
            item.add_marker(skip)
