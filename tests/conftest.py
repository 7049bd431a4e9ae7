"""Generic fixtures shared by the test modules (keep this file small: helpers that several modules need)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import textwrap
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import psutil
import pytest
from hypothesis import settings

from teleop.shared.core.config import Scenario, load_scenario

if TYPE_CHECKING:
    from tests.live_util import UpRun

# No per-example deadline: the first call of a numba-compiled function loads (or compiles) it, which
# takes far longer than any later example and would be reported as a flaky deadline. Derandomized:
# every run draws the same examples, so CI's verdict on a commit does not depend on the draw.
settings.register_profile("teleop", deadline=None, derandomize=True)
settings.load_profile("teleop")

# The test process adopts every orphan of the processes it starts (PR_SET_CHILD_SUBREAPER), so a
# grandchild whose parent died is still seen below instead of disappearing under init.
if sys.platform == "linux":
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)


# pytest-xdist's workers set COLUMNS / LINES (80 × 24); the commands the tests start would take them
# over their terminal's size (rich cut a path short with "…"). Every phase of scripts/test.sh runs its
# children with the same environment.
for _name in ("COLUMNS", "LINES"):
    os.environ.pop(_name, None)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """A test that reads the session's shared rig (``delayed_up_run``) runs with the ``rig`` tests,
    so the rig is started once, in the phase that runs them alone (scripts/test.sh)."""
    for item in items:
        if "delayed_up_run" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.rig)


def _left_behind() -> list[psutil.Process]:
    out = []
    for p in psutil.Process().children(recursive=True):
        try:
            if p.status() == psutil.STATUS_ZOMBIE:
                with contextlib.suppress(ChildProcessError, OSError):
                    os.waitpid(p.pid, os.WNOHANG)  # an adopted orphan that ended: nobody else reaps it
            else:
                out.append(p)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture(scope="module", autouse=True)
def _no_process_left_behind(request: pytest.FixtureRequest) -> Iterator[None]:
    """After each test module (its module-scoped rigs and browsers included): no process it started
    may still run (after a grace of ``TELEOP_TEST_EXIT_GRACE_S``, default 10 s, for those still
    stopping). Leftovers are killed by PID and the module fails, naming them."""
    yield
    deadline = time.monotonic() + float(os.environ.get("TELEOP_TEST_EXIT_GRACE_S", "10"))
    left = _left_behind()
    while left and time.monotonic() < deadline:
        time.sleep(0.2)
        left = _left_behind()
    if not left:
        return
    names = []
    for p in left:
        with contextlib.suppress(psutil.Error):
            names.append(f"{p.pid} {' '.join(p.cmdline())[:160]}")
            p.kill()
    _left_behind()
    pytest.fail(f"{request.module.__name__} left {len(left)} process(es) running: " + "; ".join(names))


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
    :func:`teleop.shared.core.config.load_scenario`, the path every process takes."""

    def load(text: str, overrides: list[str] | None = None) -> Scenario:
        return load_scenario(scenario_file(text), overrides)

    return load


@pytest.fixture(scope="session")
def delayed_up_run(tmp_path_factory: pytest.TempPathFactory) -> UpRun:
    """One real ``teleop up`` run (tests/live_util.py's ``DELAYED_UP_SETS``, ``DELAYED_UP_DURATION_S``),
    made once per session for the tests that only read its log (the live rig, provenance and Foxglove
    tests); its processes have all ended when it is handed out."""
    from tests.live_util import DELAYED_UP_DURATION_S, DELAYED_UP_SETS, run_up

    return run_up(tmp_path_factory.mktemp("delayed_up"), "dl", DELAYED_UP_SETS, DELAYED_UP_DURATION_S)
