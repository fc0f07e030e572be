"""Shared fixtures: the paper scenario, small builders."""

from __future__ import annotations

import builtins
import copy
from pathlib import Path

import pytest

from shoal import scenario as sc

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"


@pytest.fixture(scope="session")
def paper_raw() -> dict:
    return sc.load_raw(PAPER)


@pytest.fixture
def raw(paper_raw) -> dict:
    """A mutable deep copy of the paper scenario's raw TOML table."""
    return copy.deepcopy(paper_raw)


@pytest.fixture
def without_pelagic(monkeypatch):
    """Call it, and from then on it is as if the bellhop extra were not installed: importing
    pelagic fails (until the test ends)."""
    real = builtins.__import__

    def no_pelagic(name, *a, **kw):
        if name == "pelagic" or name.startswith("pelagic."):
            raise ImportError("No module named 'pelagic'")
        return real(name, *a, **kw)

    return lambda: monkeypatch.setattr(builtins, "__import__", no_pelagic)
