"""Generic fixtures shared by the test modules (keep this file small: helpers that several modules need)."""

from __future__ import annotations

import textwrap
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import settings

from shared.config import Scenario, load_scenario

# No per-example deadline: the first call of a numba-compiled function loads (or compiles) it, which
# takes far longer than any later example and would be reported as a flaky deadline.
settings.register_profile("teleop", deadline=None)
settings.load_profile("teleop")


@pytest.fixture
def scenario_file(tmp_path: Path) -> Callable[..., Path]:
    """``scenario_file(text, name="scenario.toml")`` writes a TOML scenario into ``tmp_path`` (the text is
    dedented, so it can be written indented inside a test) and returns its path."""

    def write(text: str, name: str = "scenario.toml") -> Path:
        path = tmp_path / name
        path.write_text(textwrap.dedent(text))
        return path

    return write


@pytest.fixture
def load_toml(scenario_file: Callable[..., Path]) -> Callable[..., Scenario]:
    """``load_toml(text, overrides=None)`` writes a scenario with :func:`scenario_file` and loads it through
    :func:`shared.config.load_scenario`, the path every process takes."""

    def load(text: str, overrides: list[str] | None = None) -> Scenario:
        return load_scenario(scenario_file(text), overrides)

    return load
