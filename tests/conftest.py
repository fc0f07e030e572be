"""Shared fixtures: the paper scenario, small builders."""

from __future__ import annotations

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
