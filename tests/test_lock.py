"""requirements.lock, the pinned set-up: checked against pyproject.toml, not against the registry.

``lock_problems`` walks the requirements of pyproject.toml (``[project] dependencies``, the ``dev``
extra, ``[build-system] requires`` and pip, which scripts/setup.sh also installs) through each pinned
dist's own requirements, read from this venv's metadata, and lists every requirement the lock does not
pin or pins outside its specifier, and every pin nothing requires. A planted defect must be found.

A newer patch release served by the registry must not change what set-up installs: an offline
"registry" of metadata-only wheels (every locked dist at its locked version plus a newer patch release
of a few) resolves, with ``-c requirements.lock``, to exactly the lock, and without it to the newer
releases. The set-up script and the Dockerfile are read to check that every install they run uses
the lock.
"""

from __future__ import annotations

import json
import os
import re
import sys
import tomllib
import zipfile
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest
from packaging.markers import default_environment
from packaging.requirements import Requirement
from packaging.version import Version

from tests.cli_util import run

ROOT = Path(__file__).resolve().parents[1]
LOCK = ROOT / "requirements.lock"
PYPROJECT = ROOT / "pyproject.toml"
SETUP = ROOT / "scripts" / "setup.sh"
# the registry's new patch releases of issue 11, and the tools set-up installs first
BUMPED = ("urllib3", "tqdm", "trimesh", "markdown-it-py", "pyparsing", "pip", "setuptools")

Requires = Callable[[str, str], list[str] | None]


def canon(name: str) -> str:
    """The normalized project name (PEP 503): lower case, runs of ``-_.`` as one ``-``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_lock(text: str) -> dict[str, str]:
    """Canonical name → pinned version of every ``name==version`` line; anything else is an error."""
    pins: dict[str, str] = {}
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        m = re.fullmatch(r"([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)", line)
        if m is None:
            raise ValueError(f"requirements.lock:{n}: not a name==version pin: {line}")
        if canon(m.group(1)) in pins:
            raise ValueError(f"requirements.lock:{n}: {m.group(1)} pinned twice")
        pins[canon(m.group(1))] = m.group(2)
    return pins


def root_requirements(pyproject: dict[str, Any]) -> list[str]:
    """What set-up installs, as pyproject.toml states it: dependencies, the dev extra, the build
    backend and pip."""
    project = pyproject["project"]
    return [
        *project.get("dependencies", []),
        *project.get("optional-dependencies", {}).get("dev", []),
        *pyproject["build-system"]["requires"],
        "pip",
    ]


def venv_requires(name: str, version: str) -> list[str] | None:
    """Requires-Dist of ``name`` as installed in this venv, or None unless it is ``version`` there."""
    try:
        dist = metadata.distribution(name)
    except metadata.PackageNotFoundError:
        return None
    return (dist.requires or []) if dist.version == version else None


def lock_problems(pyproject: dict[str, Any], pins: dict[str, str], requires: Requires = venv_requires) -> list[str]:
    """Everything that keeps ``pins`` from being the complete, consistent closure of pyproject's
    requirements (empty list: it is). ``requires(name, version)`` gives a dist's own requirements."""
    env: dict[str, str] = {k: str(v) for k, v in default_environment().items()}
    out: list[str] = []
    extras: dict[str, set[str]] = {}  # reached dist → the extras asked of it ("" for none)
    todo: list[tuple[Requirement, str]] = [(Requirement(r), "pyproject.toml") for r in root_requirements(pyproject)]
    while todo:
        req, by = todo.pop()
        name = canon(req.name)
        if name == "teleop":  # a self-reference in an extra
            continue
        if name not in pins:
            out.append(f"{by} requires {req}: not pinned in requirements.lock")
            continue
        if not req.specifier.contains(pins[name], prereleases=True):
            out.append(f"{by} requires {req}: requirements.lock pins {name}=={pins[name]}")
        asked = {"", *req.extras}
        new = asked - extras.get(name, set())
        if not new:
            continue
        first = name not in extras
        extras.setdefault(name, set()).update(new)
        deps = requires(name, pins[name])
        if deps is None:
            if first:
                out.append(f"{name}=={pins[name]}: no metadata in this venv (run scripts/setup.sh --dev)")
            continue
        for d in deps:
            dreq = Requirement(d)
            if dreq.marker is None or any(dreq.marker.evaluate(env | {"extra": e}) for e in new):
                todo.append((dreq, f"{name}=={pins[name]}"))
    out += [f"requirements.lock pins {n}=={v}, which nothing requires" for n, v in pins.items() if n not in extras]
    return sorted(out)


def _pyproject() -> dict[str, Any]:
    return tomllib.loads(PYPROJECT.read_text())


def _pins() -> dict[str, str]:
    return read_lock(LOCK.read_text())


# --- the lock against pyproject.toml --------------------------------------------------------------


def test_lock_is_the_closure_of_pyproject() -> None:
    assert lock_problems(_pyproject(), _pins()) == []


def test_lock_header_says_how_to_refresh() -> None:
    text = LOCK.read_text()
    assert "scripts/lock.sh" in text.split("\n", 4)[3]
    names = list(read_lock(text))
    assert names == sorted(names) and "teleop" not in names


def test_lock_problems_are_found() -> None:
    pyproject, pins = _pyproject(), _pins()
    # a dependency the lock lacks (one added to pyproject.toml without rerunning scripts/lock.sh)
    more = json.loads(json.dumps(pyproject))
    more["project"]["optional-dependencies"]["dev"].append("new-dependency>=1.0")
    assert lock_problems(more, pins) == ["pyproject.toml requires new-dependency>=1.0: not pinned in requirements.lock"]
    # a pin outside the range pyproject asks for
    narrow = json.loads(json.dumps(pyproject))
    narrow["project"]["dependencies"] = [
        f"numpy>{pins['numpy']}" if canon(Requirement(r).name) == "numpy" else r
        for r in narrow["project"]["dependencies"]
    ]
    assert lock_problems(narrow, pins) == [
        f"pyproject.toml requires numpy>{pins['numpy']}: requirements.lock pins numpy=={pins['numpy']}"
    ]
    # a transitive requirement missing: markdown-it-py needs mdurl
    assert "markdown-it-py==" + pins["markdown-it-py"] + " requires mdurl" in " ".join(
        lock_problems(pyproject, {k: v for k, v in pins.items() if k != "mdurl"})
    )
    # the build backend missing, and a stale pin
    found = lock_problems(pyproject, {k: v for k, v in pins.items() if k != "setuptools"} | {"unused": "1.0"})
    assert any(p.startswith("pyproject.toml requires setuptools") for p in found), found
    assert "requirements.lock pins unused==1.0, which nothing requires" in found, found
    with pytest.raises(ValueError, match=r"not a name==version pin: numpy>=1\.26"):
        read_lock("numpy>=1.26\n")


def test_venv_matches_lock() -> None:
    """Set-up installed every pin (fails when the venv is older than the lock: scripts/setup.sh --dev)."""
    wrong = {}
    for name, version in _pins().items():
        try:
            have = metadata.version(name)
        except metadata.PackageNotFoundError:
            have = "missing"
        if have != version:
            wrong[name] = f"{have}, locked {version}"
    assert wrong == {}


# --- a newer release on the registry changes nothing ---------------------------------------------


def _wheel(registry: Path, name: str, version: str, requires: list[str]) -> None:
    """A metadata-only wheel of ``name`` ``version`` with the Requires-Dist (and Provides-Extra) given."""
    stem = f"{re.sub(r'[-_.]+', '_', name).lower()}-{version}"
    extras = sorted({m for r in requires for m in re.findall(r"""extra\s*==\s*["']([^"']+)["']""", r)})
    meta = "".join(
        [
            f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n",
            *(f"Provides-Extra: {e}\n" for e in extras),
            *(f"Requires-Dist: {r}\n" for r in requires),
        ]
    )
    wheel = "Wheel-Version: 1.0\nGenerator: tests/test_lock.py\nRoot-Is-Purelib: true\nTag: py3-none-any\n"
    files = {f"{stem}.dist-info/METADATA": meta, f"{stem}.dist-info/WHEEL": wheel}
    record = "".join(f"{p},,\n" for p in files) + f"{stem}.dist-info/RECORD,,\n"
    with zipfile.ZipFile(registry / f"{stem}-py3-none-any.whl", "w") as z:
        for p, text in {**files, f"{stem}.dist-info/RECORD": record}.items():
            z.writestr(p, text)


def _newer_patch(version: str) -> str:
    v = Version(version)
    return ".".join(map(str, (*v.release[:-1], v.release[-1] + 1)))


def _resolve(registry: Path, tmp: Path, constrain: bool) -> tuple[dict[str, str], set[str]]:
    """What ``pip install`` would install of pyproject's requirements from ``registry`` alone, with or
    without ``-c requirements.lock``: (name → version, the URLs it would download from)."""
    report = tmp / f"report-{constrain}.json"
    # no config file, no PIP_* variable: the machine's find-links, indexes and constraint stay out
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PIP_", "_PIP"))}
    env["PIP_CONFIG_FILE"] = os.devnull
    argv = [sys.executable, "-m", "pip", "install", "--isolated", "--disable-pip-version-check", "-q"]
    argv += ["--dry-run", "--ignore-installed", "--no-index", "--find-links", str(registry), "--report", str(report)]
    argv += ["-c", str(LOCK)] if constrain else []
    r = run([*argv, *root_requirements(_pyproject())], timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    items = json.loads(report.read_text())["install"]
    return {canon(i["metadata"]["name"]): i["metadata"]["version"] for i in items}, {
        i["download_info"]["url"] for i in items
    }


@pytest.mark.live
def test_newer_patch_release_does_not_change_the_install(tmp_path: Path) -> None:
    pins = _pins()
    registry = tmp_path / "registry"
    registry.mkdir()
    bumped = {n: _newer_patch(pins[n]) for n in BUMPED if n in pins}
    assert len(bumped) >= 5, bumped
    for name, version in pins.items():
        requires = venv_requires(name, version)
        assert requires is not None, f"{name}=={version} is not installed here (run scripts/setup.sh --dev)"
        _wheel(registry, name, version, requires)
        if name in bumped:
            _wheel(registry, name, bumped[name], requires)

    locked, urls = _resolve(registry, tmp_path, constrain=True)
    assert locked == pins
    assert all(u.startswith(registry.as_uri() + "/") for u in urls), urls
    # the same without the lock takes the registry's newest: the check above can fail
    free, _ = _resolve(registry, tmp_path, constrain=False)
    assert {n: free[n] for n in bumped} == bumped
    assert free == pins | bumped


# --- set-up and the image install with the lock ---------------------------------------------------


def test_setup_installs_with_the_lock() -> None:
    text = SETUP.read_text()
    assert re.search(r"^lock=requirements\.lock$", text, re.M)
    installs = [ln.strip() for ln in text.splitlines() if "pip install" in ln and not ln.lstrip().startswith("#")]
    assert len(installs) == 2, installs
    assert all(" -c $lock " in ln for ln in installs), installs
    assert not any("--upgrade" in ln or " -U " in ln for ln in installs), installs
    # the tools first: pip and the build backend, which the editable build then uses as installed
    assert re.search(r'-c \$lock pip "\$\{build_reqs\[@\]\}"$', installs[0]), installs[0]
    assert '["build-system"]["requires"]' in text
    assert "--no-build-isolation -e" in installs[1] and "'.[dev]'" in text
    # it re-installs when pyproject.toml or the lock is newer than its stamp
    assert '[ pyproject.toml -nt "$1" ] || [ $lock -nt "$1" ]' in text


def test_dockerfile_installs_with_the_lock() -> None:
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert "COPY requirements.lock pyproject.toml ./" in text
    runs = re.findall(r"pip install [^&\\\n]*", text)
    assert len(runs) == 3 and all("-c requirements.lock" in r for r in runs), runs
    assert '["build-system"]["requires"]' in text and '["project"]["dependencies"]' in text
    assert "pip install -c requirements.lock --no-build-isolation ." in text
