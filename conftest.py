"""Repository-wide pytest fixtures: access to ../shared with the project's skip rule.

Tests needing shared data skip when it is absent, unless FOLLOWME_REQUIRE_SHARED=1 (CI), where they fail.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

SHARED_DIR = Path(os.environ.get("FOLLOWME_SHARED_DIR", Path(__file__).resolve().parent.parent / "shared"))


def shared_path(relative: str) -> Path:
    """Return ../shared/<relative>, skipping (or failing under FOLLOWME_REQUIRE_SHARED=1) when absent."""
    path = SHARED_DIR / relative
    if not path.exists():
        message = f"shared data missing: {path}"
        if os.environ.get("FOLLOWME_REQUIRE_SHARED") == "1":
            pytest.fail(message + " (FOLLOWME_REQUIRE_SHARED=1)")
        pytest.skip(message)
    return path


@pytest.fixture
def shared() -> "callable":
    """Fixture form of shared_path: `shared("data/sequences")`."""
    return shared_path
