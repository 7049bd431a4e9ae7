"""How a log was made: the ``provenance`` metadata record and the ``scenario.toml`` attachment that
``teleop sim`` and ``teleop record`` write into every log, and reading them back.

The record holds strings (MCAP metadata): ``source`` (``teleop sim`` or the live site that ran the
scenario), ``scenario`` (the name or file given), ``overrides`` (the ``--set`` list, JSON),
``teleop_version``, ``teleop_commit`` (when known), the versions of ``zenoh``, ``mcap``, ``numpy``
and ``python``, ``host`` and ``started`` (UTC, ISO 8601) / ``started_ns``. The attachment is the
resolved scenario (after the overrides) as TOML (:func:`teleop.shared.core.config.scenario_toml`): it loads to
the very tree the run used, which is what ``teleop sim --from-log`` re-runs.
"""

from __future__ import annotations

import json
import platform
import socket
import time
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

from teleop.shared.core.config import Scenario, scenario_toml
from teleop.shared.core.errors import UserError
from teleop.shared.core.version import git_commit, version
from teleop.shared.log.mcaplog import LogAttachment, Provenance, read_provenance

__all__ = ["SCENARIO_ATTACHMENT", "LogScenario", "build", "from_fields", "log_scenario", "provenance_fields"]

SCENARIO_ATTACHMENT = "scenario.toml"
TOML_MEDIA_TYPE = "application/toml"
LIBRARIES = ("eclipse-zenoh", "mcap", "numpy")


def _dist_version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def provenance_fields(
    source: str, scenario: str, overrides: list[str], started_ns: int | None = None
) -> dict[str, str]:
    """The ``provenance`` record's fields for a run started at ``started_ns`` (now by default)."""
    ns = time.time_ns() if started_ns is None else started_ns
    out = {
        "source": source,
        "scenario": scenario,
        "overrides": json.dumps(list(overrides)),
        "teleop_version": version(),
    }
    commit = git_commit()
    if commit:
        out["teleop_commit"] = commit
    for lib in LIBRARIES:
        out[lib.removeprefix("eclipse-")] = _dist_version(lib)
    out["python"] = platform.python_version()
    out["host"] = socket.gethostname()
    out["started"] = datetime.fromtimestamp(ns / 1e9, UTC).isoformat(timespec="seconds")
    out["started_ns"] = str(ns)
    return out


def from_fields(fields: dict[str, str], toml: str, log_time_ns: int = 0) -> Provenance:
    """The provenance of a log: ``fields`` and the resolved scenario's TOML as the attachment."""
    att = LogAttachment(SCENARIO_ATTACHMENT, TOML_MEDIA_TYPE, toml.encode(), log_time_ns, int(fields["started_ns"]))
    return Provenance(dict(fields), (att,))


def build(
    s: Scenario,
    source: str,
    scenario: str,
    overrides: list[str],
    extra: dict[str, str] | None = None,
    log_time_ns: int = 0,
) -> Provenance:
    """The provenance of a run of ``s`` (``scenario`` as the user named it, with ``overrides``; ``extra``
    fields added to the record)."""
    fields = provenance_fields(source, scenario, overrides) | (extra or {})
    return from_fields(fields, scenario_toml(s), log_time_ns)


class LogScenario:
    """What a log says it ran: its provenance fields and the resolved scenario's TOML."""

    def __init__(self, path: str | Path) -> None:
        try:
            self.fields, atts = read_provenance(path)
        except FileNotFoundError:
            raise UserError(f"{path}: no such log") from None
        except Exception as e:  # any reader error: not an MCAP file, or one without a summary
            raise UserError(f"{path}: cannot read its provenance ({type(e).__name__}; teleop recover?)") from None
        att = atts.get(SCENARIO_ATTACHMENT)
        if att is None:
            raise UserError(f"{path}: carries no {SCENARIO_ATTACHMENT} attachment (a log written before provenance)")
        try:
            self.toml = att.data.decode()
        except UnicodeDecodeError:
            raise UserError(f"{path}: its {SCENARIO_ATTACHMENT} is not UTF-8 text") from None
        self.path = Path(path)

    @property
    def overrides(self) -> list[str]:
        try:
            v = json.loads(self.fields.get("overrides", "[]"))
        except ValueError:
            return []
        return [str(x) for x in v] if isinstance(v, list) else []


def log_scenario(path: str | Path) -> LogScenario:
    """The scenario a log records (UserError, one line, if it records none)."""
    return LogScenario(path)
