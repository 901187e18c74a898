"""Repository-wide pytest fixtures: access to ../shared with the project's skip rule.

Tests needing shared data skip when it is absent, unless FOLLOWME_REQUIRE_SHARED=1 (CI), where they fail.
"""
from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import pytest

SHARED_DIR = Path(os.environ.get("FOLLOWME_SHARED_DIR", Path(__file__).resolve().parent.parent / "shared"))

_running: pytest.Item | None = None  # the test being set up or run: shared_path checks its marker


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    global _running
    _running = item


def shared_path(relative: str) -> Path:
    """Return ../shared/<relative>, skipping (or failing under FOLLOWME_REQUIRE_SHARED=1) when absent."""
    if _running is not None and _running.get_closest_marker("shared") is None:
        pytest.fail(f"{_running.nodeid} reads ../shared/{relative} but is not marked @pytest.mark.shared "
                    "(so `-m 'not shared'` would still run it)", pytrace=False)
    path = SHARED_DIR / relative
    if not path.exists():
        message = f"shared data missing: {path}"
        if os.environ.get("FOLLOWME_REQUIRE_SHARED") == "1":
            pytest.fail(message + " (FOLLOWME_REQUIRE_SHARED=1)")
        pytest.skip(message)
    return path


@pytest.fixture
def shared() -> Callable[[str], Path]:
    """Fixture form of shared_path: `shared("data/sequences")`."""
    return shared_path
