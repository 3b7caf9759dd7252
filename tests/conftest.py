"""Shared test fixtures."""

from __future__ import annotations

import ulc_teleop  # noqa: F401  (first: it picks MuJoCo's offscreen GL backend before mujoco is imported)
import json
from pathlib import Path

import pytest

FACTS = Path(__file__).resolve().parents[2] / "shared" / "reference" / "g1_29dof_facts.json"


@pytest.fixture(scope="session")
def published_facts() -> dict:
    """The published G1 figures handed to the project, for cross-checking our description."""
    if not FACTS.exists():
        pytest.skip(f"published facts not found at {FACTS}")
    return json.loads(FACTS.read_text())
