"""The fast inner loop stays honest: every test that starts a process or opens a Zenoh session carries
the ``live`` marker, so ``pytest -m "not live and not browser and not netns"`` runs none of them.

Found by reading the source of the test modules (``ast``), not by running them. A test "starts a
process" when its body, its fixtures (its own module's and tests/conftest.py's) or the functions and
classes it uses (its module's, and tests/cli_util.py's, tests/live_util.py's, tests/netns_util.py's,
followed to any depth) call ``subprocess.Popen``/``run``/``call``/``check_*``, ``os.fork``/``system``/
``popen``/``posix_spawn``/``exec*``/``spawn*``, ``multiprocessing``, a process pool, ``zenoh.open``, or the
session openers of teleop.shared.runtime (``open_session``, ``open_watched``, ``Bus``, ``watch_alive``).
Type annotations do not count. It is marked when the module's ``pytestmark`` or the test's own
decorators hold ``pytest.mark.live``.
"""

from __future__ import annotations

import ast
import functools
import textwrap
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

TESTS = Path(__file__).resolve().parent
HELPERS = ("cli_util", "live_util", "netns_util", "conftest")

# (module, name) pairs that start a process or open a Zenoh session, whether used as ``module.name``
# or imported by name.
_OS_SPAWN = ("fork", "forkpty", "system", "popen", "posix_spawn", "posix_spawnp")
_OS_EXEC = tuple(f"{w}{v}{e}" for w in ("exec", "spawn") for v in ("l", "v", "lp", "vp") for e in ("", "e"))
PRIMITIVES = {
    *(("subprocess", n) for n in ("Popen", "run", "call", "check_call", "check_output", "getoutput")),
    *(("os", n) for n in (*_OS_SPAWN, *_OS_EXEC)),
    ("asyncio", "create_subprocess_exec"),
    ("asyncio", "create_subprocess_shell"),
    ("pty", "spawn"),
    ("concurrent.futures", "ProcessPoolExecutor"),
    ("zenoh", "open"),
    ("teleop.shared.runtime.session", "open_session"),
    ("teleop.shared.runtime.session", "open_watched"),
    ("teleop.shared.runtime.bus", "Bus"),
    ("teleop.shared.runtime.rig_watch", "watch_alive"),
}
PRIMITIVE_MODULES = ("multiprocessing",)  # any use of these
# Helpers that start a process only when called with a keyword: (module, function) → keyword. A use
# counts only where the call passes it (tests/test_inspect_plot.py's ``ok`` runs the command in this
# process unless it is given ``env``).
ONLY_WITH_KEYWORD = {("test_inspect_plot", "ok"): "env"}


@dataclass
class _Def:
    """A module-level function or class: the names it uses and whether it is a test or a fixture."""

    name: str
    line: int
    names: set[str] = field(default_factory=set)  # plain names it loads (and a test's/fixture's arguments)
    dotted: set[tuple[str, str]] = field(default_factory=set)  # ``a.b`` uses, as (a, b)
    keywords: set[tuple[str, str]] = field(default_factory=set)  # (function, keyword) of its calls ``f(k=...)``
    imports: dict[str, tuple[str, str]] = field(default_factory=dict)  # its own imports: local → (module, name)
    marked_live: bool = False
    is_test: bool = False


@dataclass
class _Module:
    name: str
    defs: dict[str, _Def]
    imports: dict[str, tuple[str, str]]  # module-level: local name → (module, name); name "" for a module
    marked_live: bool


def _is_live_mark(node: ast.expr) -> bool:
    """Whether ``node`` is ``pytest.mark.live`` (called or not), or a list/tuple holding it."""
    if isinstance(node, ast.Call):
        node = node.func
    if isinstance(node, ast.List | ast.Tuple):
        return any(_is_live_mark(e) for e in node.elts)
    return ast.unparse(node) in ("pytest.mark.live", "mark.live")


def _imports(node: ast.Import | ast.ImportFrom, package: str) -> Iterator[tuple[str, tuple[str, str]]]:
    """(local name, (module, name)) of one import statement; ``name`` is "" for a whole module."""
    if isinstance(node, ast.Import):
        for a in node.names:
            if a.asname:
                yield a.asname, (a.name, "")
            else:
                yield a.name.split(".")[0], (a.name.split(".")[0], "")
        return
    module = node.module or ""
    if node.level:
        module = f"{package}.{module}" if module else package
    for a in node.names:
        yield a.asname or a.name, (module, a.name)


class _Uses(ast.NodeVisitor):
    """The names and ``a.b`` uses in a function or class body, type annotations left out."""

    def __init__(self, d: _Def, package: str) -> None:
        self.d = d
        self.package = package

    def visit_Name(self, node: ast.Name) -> None:
        self.d.names.add(node.id)

    def visit_Attribute(self, node: ast.Attribute) -> None:
        chain = ast.unparse(node.value)
        self.d.dotted.add((chain, node.attr))
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        if isinstance(node.func, ast.Name):
            self.d.keywords.update((node.func.id, k.arg) for k in node.keywords if k.arg)
        self.generic_visit(node)

    def visit_Import(self, node: ast.Import) -> None:
        self.d.imports.update(_imports(node, self.package))

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        self.d.imports.update(_imports(node, self.package))

    def visit_arg(self, node: ast.arg) -> None:
        pass  # its annotation is not a use

    def visit_AnnAssign(self, node: ast.AnnAssign) -> None:
        self.visit(node.target)
        if node.value is not None:
            self.visit(node.value)

    def _function(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        for dec in node.decorator_list:
            self.visit(dec)
        self.visit(node.args)
        for stmt in node.body:
            self.visit(stmt)

    visit_FunctionDef = _function
    visit_AsyncFunctionDef = _function


def _is_fixture(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    return any("fixture" in ast.unparse(d.func if isinstance(d, ast.Call) else d) for d in node.decorator_list)


def parse_module(name: str, source: str, package: str = "tests") -> _Module:
    """The module-level definitions of one test or helper module, with what each uses."""
    tree = ast.parse(source)
    defs: dict[str, _Def] = {}
    imports: dict[str, tuple[str, str]] = {}
    marked = False
    for node in tree.body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            imports.update(_imports(node, package))
        elif isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            is_mark = any(isinstance(t, ast.Name) and t.id == "pytestmark" for t in targets)
            if is_mark and node.value is not None and _is_live_mark(node.value):
                marked = True
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            d = _Def(node.name, node.lineno)
            if isinstance(node, ast.ClassDef):
                for stmt in node.body:
                    _Uses(d, package).visit(stmt)
            else:
                d.is_test = node.name.startswith("test")
                d.marked_live = any(_is_live_mark(dec) for dec in node.decorator_list)
                _Uses(d, package).visit(node)
                if d.is_test or _is_fixture(node):  # arguments name fixtures
                    d.names.update(a.arg for a in (*node.args.posonlyargs, *node.args.args, *node.args.kwonlyargs))
            defs[node.name] = d
    return _Module(name, defs, imports, marked)


def _primitive(ref: tuple[str, str]) -> bool:
    module, name = ref
    if module.split(".")[0] in PRIMITIVE_MODULES:
        return True
    return (module, name) in PRIMITIVES


class Index:
    """Which definitions of a set of modules start a process or open a session, followed through
    their uses of each other (a fixpoint over the whole set)."""

    def __init__(self, modules: dict[str, _Module]) -> None:
        self.modules = modules
        self.why: dict[tuple[str, str], str] = {}  # (module, def) → what it uses that spawns
        changed = True
        while changed:
            changed = False
            for m in modules.values():
                for d in m.defs.values():
                    key = (m.name, d.name)
                    if key not in self.why:
                        reason = self._uses_spawner(m, d)
                        if reason is not None:
                            self.why[key] = reason
                            changed = True

    def _resolve(self, m: _Module, d: _Def, local: str) -> tuple[str, str] | None:
        return d.imports.get(local) or m.imports.get(local)

    def _spawns(self, ref: tuple[str, str]) -> bool:
        """Whether an imported (module, name) spawns: a primitive, or a spawning def of an indexed module."""
        module, name = ref
        if _primitive(ref):
            return True
        short = module.removeprefix("tests.")
        return short in self.modules and (short, name) in self.why

    def _uses_spawner(self, m: _Module, d: _Def) -> str | None:
        for base, attr in sorted(d.dotted):
            ref = self._resolve(m, d, base.split(".")[0])
            if ref is not None and ref[1] == "":  # ``module.attr`` on an imported module
                full = ref[0] + base.removeprefix(base.split(".")[0])
                if self._spawns((full, attr)):
                    return f"{base}.{attr}"
        for name in sorted(d.names):
            if name != d.name and name in m.defs:
                keyword = ONLY_WITH_KEYWORD.get((m.name, name))
                if (m.name, name) in self.why and (keyword is None or (name, keyword) in d.keywords):
                    return name
                continue
            ref = self._resolve(m, d, name)
            if ref is not None:
                if self._spawns(ref) or (ref[1] == "" and ref[0].split(".")[0] in PRIMITIVE_MODULES):
                    return name
            elif m.name != "conftest" and ("conftest", name) in self.why:  # a fixture of tests/conftest.py
                return name
        return None

    def unmarked(self, module: str) -> list[str]:
        """``test_x.py::name (line N): uses WHAT`` for each test of ``module`` that spawns unmarked."""
        m = self.modules[module]
        out = []
        for d in m.defs.values():
            if d.is_test and (m.name, d.name) in self.why and not (m.marked_live or d.marked_live):
                out.append(f"{module}.py::{d.name} (line {d.line}): uses {self.why[(m.name, d.name)]}")
        return out


@functools.cache
def _parsed(path: Path) -> _Module:
    return parse_module(path.stem, path.read_text())


def index(extra: dict[str, str] | None = None) -> Index:
    """The index of tests/'s helper and test modules; with ``extra`` (name → source), of the helper
    modules and those sources only."""
    paths = [
        p for p in sorted(TESTS.glob("*.py")) if p.stem in HELPERS or (extra is None and p.stem.startswith("test_"))
    ]
    modules = {p.stem: _parsed(p) for p in paths}
    modules.update({name: parse_module(name, src) for name, src in (extra or {}).items()})
    return Index(modules)


def test_every_test_that_starts_a_process_is_marked_live() -> None:
    """No test in tests/ starts a process or opens a Zenoh session without the ``live`` marker."""
    idx = index()
    bad = [line for name in sorted(idx.modules) if name.startswith("test_") for line in idx.unmarked(name)]
    assert not bad, "mark these live (pytestmark = pytest.mark.live, or @pytest.mark.live):\n" + "\n".join(bad)


def _unmarked(source: str) -> list[str]:
    return [line.split(" ")[0] for line in index({"test_probe": textwrap.dedent(source)}).unmarked("test_probe")]


def test_the_scan_finds_a_process_started_unmarked() -> None:
    """The check can fail: an unmarked test that starts a process, directly or through a helper, a
    fixture, tests/cli_util.py or tests/live_util.py, is found; a marked one, a pure one and an
    in-process command (tests/cli_util.py's ``teleop_main``) are not."""
    found = _unmarked(
        """
        import subprocess
        import sys
        from subprocess import Popen as P

        import pytest
        import zenoh

        from tests.cli_util import teleop, teleop_main
        from tests.live_util import Proc, rig

        def helper():
            return subprocess.run([sys.executable, "-c", "pass"])

        @pytest.fixture
        def child():
            yield P([sys.executable])

        def test_direct():
            subprocess.Popen(["true"])

        def test_via_helper():
            helper()

        def test_via_fixture(child):
            pass

        def test_via_cli_util():
            teleop("--version")

        def test_via_live_util(tmp_path):
            with rig(tmp_path):
                Proc("x", ["true"], tmp_path)

        def test_session():
            with zenoh.open(zenoh.Config()):
                pass

        def test_shared_rig(delayed_up_run):
            pass

        def test_local_import():
            from teleop.shared.runtime.session import open_session
            open_session(None)

        @pytest.mark.live
        def test_marked():
            subprocess.Popen(["true"])

        def test_in_process():
            teleop_main("sim", "paper_loss2")

        def test_annotation_only(p: subprocess.Popen[str]) -> None:
            assert p is None or p.poll() is not None

        def test_pure():
            assert 1 + 1 == 2
        """
    )
    assert found == [
        "test_probe.py::test_direct",
        "test_probe.py::test_via_helper",
        "test_probe.py::test_via_fixture",
        "test_probe.py::test_via_cli_util",
        "test_probe.py::test_via_live_util",
        "test_probe.py::test_session",
        "test_probe.py::test_shared_rig",
        "test_probe.py::test_local_import",
    ]


def test_a_module_mark_covers_every_test() -> None:
    """``pytestmark = pytest.mark.live`` (alone or in a list) marks every test of the module."""
    for mark in ("pytest.mark.live", "[pytest.mark.browser, pytest.mark.live]"):
        src = f"import subprocess\nimport pytest\npytestmark = {mark}\ndef test_x():\n    subprocess.run(['true'])\n"
        assert _unmarked(src) == []
    assert _unmarked("import subprocess\nimport pytest\npytestmark = pytest.mark.browser\n"
                     "def test_x():\n    subprocess.run(['true'])\n") == ["test_probe.py::test_x"]  # fmt: skip


def test_a_keyword_exception_counts_only_calls_without_the_keyword() -> None:
    """tests/test_inspect_plot.py's ``ok`` runs in this process unless given ``env``: the test that
    passes ``env`` starts a process, one that only reads logs through ``ok`` does not."""
    idx = index()
    assert ("test_inspect_plot", "test_plot_sim_log_without_display") in idx.why
    assert ("test_inspect_plot", "test_inspect_summary_equals_sim") not in idx.why
