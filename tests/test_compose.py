"""The compose files, validated without a Docker engine (there is none on our machines).

``problems(...)`` reads docker/docker-compose.yml (and the secure override) the way ``docker compose``
would and lists everything that would break a real ``up``: a command that is not a teleop subcommand
or whose arguments do not parse, a referenced file that does not exist, endpoints and ports that do not
agree with the router's listen endpoint, missing health checks or restart policies, a Dockerfile that
copies what .dockerignore excludes. The real files must have no problems, and each kind of defect,
planted in a copy, must be found (a validator that cannot fail proves nothing).
"""

from __future__ import annotations

import argparse
import copy
import fnmatch
import functools
import importlib.util
import json
import os
import re
import shlex
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from tests.netns_util import container_paths, host_argv, load_compose

ROOT = Path(__file__).resolve().parents[1]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "docker-compose.yml"
SECURE = DOCKER / "secure" / "compose.yml"
TELEOP_SERVICES = {"master", "slave", "channel", "recorder", "dashboard"}
# service → the role name of its liveliness token (docs/contract.md) and its subcommand
SUBCOMMAND = {
    "master": "master",
    "slave": "slave",
    "channel": "channel",
    "recorder": "record",
    "dashboard": "dashboard",
}


def _healthcheck_parser() -> argparse.ArgumentParser:
    spec = importlib.util.spec_from_file_location("healthcheck", DOCKER / "healthcheck.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    parser: argparse.ArgumentParser = mod.build_parser()
    return parser


_ERRORS: list[str] = []


@functools.cache
def _cli_parser() -> argparse.ArgumentParser:
    """The real ``teleop`` parser, with ``error`` recording the message instead of printing and exiting."""
    from teleop.cli.main import build_parser

    parser = build_parser()

    def error(message: str) -> Any:
        _ERRORS.append(message)
        raise SystemExit(2)

    def patch(p: argparse.ArgumentParser) -> None:
        p.error = error  # type: ignore[method-assign]
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for sp in a.choices.values():
                    patch(sp)

    patch(parser)
    return parser


def _teleop_parse(argv: list[str]) -> tuple[argparse.Namespace | None, str]:
    """Parse a teleop command line with the real CLI parser; (namespace, '') or (None, error)."""
    _ERRORS.clear()
    try:
        return _cli_parser().parse_args(argv), ""
    except SystemExit:
        return None, _ERRORS[0] if _ERRORS else "exited while parsing"


def _endpoint(ep: str) -> tuple[str, str, int]:
    m = re.fullmatch(r"(tcp|tls|udp|quic)/(\[[^\]]+\]|[^:]+):(\d+)", ep)
    assert m, ep
    return m.group(1), m.group(2).strip("[]"), int(m.group(3))


def _dockerignored(path: str, patterns: list[str]) -> bool:
    """.dockerignore semantics for our patterns: last match wins, ``!`` re-includes."""
    ignored = False
    for pat in patterns:
        neg = pat.startswith("!")
        pat = pat[1:] if neg else pat
        pat = pat.rstrip("/")
        anywhere = pat.startswith("**/") and fnmatch.fnmatch(Path(path).name, pat[3:])
        if pat == "**" or fnmatch.fnmatch(path, pat) or path.startswith(pat + "/") or anywhere:
            ignored = not neg
    return ignored


def dockerfile_problems(dockerfile: Path, context: Path, dockerignore: Path) -> list[str]:
    out: list[str] = []
    lines = [ln.strip() for ln in dockerfile.read_text().splitlines()]
    joined = " ".join(lines)
    patterns = [ln.strip() for ln in dockerignore.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    for ln in lines:
        if ln.startswith("COPY ") and "--from=" not in ln:
            *srcs, _dst = shlex.split(ln)[1:]
            for src in srcs:
                if not (context / src).exists():
                    out.append(f"Dockerfile: COPY {src}: no such file in the build context")
                elif _dockerignored(src, patterns):
                    out.append(f"Dockerfile: COPY {src}: excluded by .dockerignore")
    # every folder the teleop package links to (teleop/shared -> ../shared, ...) must be copied before
    # `pip install .`, or the wheel silently lacks that subpackage
    copied = {shlex.split(ln)[1] for ln in lines if ln.startswith("COPY ") and "--from=" not in ln}
    for link in sorted(p for p in (context / "teleop").iterdir() if p.is_symlink()):
        pkg = Path(os.readlink(link)).name
        if pkg not in copied:
            out.append(f"Dockerfile: package {pkg} (teleop/{link.name}) is not copied into the image")
    users = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    if not users or users[-1] in ("root", "0"):
        out.append("Dockerfile: the final USER must not be root")
    if 'ENTRYPOINT ["teleop"]' not in lines:
        out.append('Dockerfile: ENTRYPOINT must be ["teleop"]')
    installs = re.findall(r"pip install [^&\\]*", joined)
    if not installs:
        out.append("Dockerfile: no pip install")
    for cmd in installs:
        if "-c requirements.lock" not in cmd:
            out.append(f"Dockerfile: `{cmd.strip()}` must be constrained by -c requirements.lock")
    if not re.search(r"FROM python:\S*slim", joined):
        out.append("Dockerfile: base image must be a slim python image")
    return out


def problems(
    doc: dict[str, Any],
    compose_file: Path = COMPOSE,
    secrets_dir: Path | None = None,
    router_config: dict[str, Any] | None = None,
) -> list[str]:
    """Everything wrong with a loaded compose document (empty list: valid)."""
    import zenoh

    out: list[str] = []
    base = compose_file.parent
    services: dict[str, Any] = doc.get("services", {})
    missing = ({"router"} | TELEOP_SERVICES) - set(services)
    if missing:
        return [f"services missing: {sorted(missing)}"]

    # -- router: the official image, a config file, its listen endpoint
    router = services["router"]
    if not str(router.get("image", "")).startswith("eclipse/zenoh:"):
        out.append("router: image must be the official eclipse/zenoh")
    else:
        from importlib.metadata import version

        tag = str(router["image"]).split(":", 1)[1]
        if tag != version("eclipse-zenoh"):
            out.append(f"router: image tag {tag} != eclipse-zenoh {version('eclipse-zenoh')} (the clients' version)")
    cmd = [str(c) for c in router.get("command", [])]
    if "--no-multicast-scouting" not in cmd:
        out.append("router: zenohd must run with --no-multicast-scouting")
    if "-c" not in cmd or cmd.index("-c") + 1 >= len(cmd):
        return [*out, "router: zenohd needs -c CONFIG"]
    conf_path = cmd[cmd.index("-c") + 1]
    mounts = container_paths(compose_file, router, {})
    secrets = doc.get("secrets", {})
    rconf: dict[str, Any] | None = router_config
    if rconf is None:
        host = host_argv([conf_path], mounts)[0]
        if not Path(host).is_file():
            return [*out, f"router: config {conf_path} is not a mounted file"]
        zconf = zenoh.Config.from_file(host)
        rconf = {
            "mode": json.loads(zconf.get_json("mode")),
            "listen": json.loads(zconf.get_json("listen/endpoints")),
            "multicast": json.loads(zconf.get_json("scouting/multicast/enabled")),
        }
    if rconf["mode"] != "router":
        out.append("router: config mode must be router")
    if rconf["multicast"] is not False:
        out.append("router: multicast scouting must be off in its config")
    listen = rconf["listen"]
    if not isinstance(listen, list) or len(listen) != 1:
        return [*out, f"router: exactly one explicit listen endpoint expected, got {listen}"]
    proto, _addr, port = _endpoint(listen[0])
    if not router.get("healthcheck", {}).get("test"):
        out.append("router: no health check")
    if router.get("restart") not in ("unless-stopped", "always"):
        out.append("router: restart policy should keep it up (unless-stopped)")

    # -- the teleop services
    for name in sorted(TELEOP_SERVICES):
        svc = services[name]
        argv = [str(a) for a in svc.get("command", [])]
        if not argv or argv[0] != SUBCOMMAND[name]:
            out.append(f"{name}: command must start with the subcommand {SUBCOMMAND[name]!r}, got {argv[:1]}")
            continue
        from teleop.cli.main import COMMANDS

        if argv[0] not in COMMANDS:
            out.append(f"{name}: {argv[0]!r} is not a teleop subcommand (teleop.cli.main.COMMANDS)")
            continue
        args, err = _teleop_parse(argv)
        if args is None:
            out.append(f"{name}: `teleop {' '.join(argv)}` does not parse: {err}")
            continue
        if args.mode != "client":
            out.append(f"{name}: --mode must be client (all traffic through the router), got {args.mode}")
        if len(args.connect) != 1:
            out.append(f"{name}: exactly one --connect endpoint expected, got {args.connect}")
        else:
            cproto, chost, cport = _endpoint(args.connect[0])
            if chost != "router" or cport != port or cproto != proto:
                out.append(f"{name}: --connect {args.connect[0]} does not match the router's {listen[0]}")
        deps = svc.get("depends_on", {})
        if "router" not in deps:
            out.append(f"{name}: must depend on router")
        if not svc.get("healthcheck", {}).get("test"):
            out.append(f"{name}: no health check")
        if not svc.get("restart"):
            out.append(f"{name}: no restart policy")
        if svc.get("build"):
            ctx = (base / svc["build"]["context"]).resolve()
            if not (ctx / svc["build"]["dockerfile"]).is_file():
                out.append(f"{name}: build dockerfile missing")
        # files the command refers to, through the service's mounts and secrets
        paths = container_paths(compose_file, svc, {"runs": "/nonexistent-named-volume"})
        for s in svc.get("secrets", []):
            sname = s if isinstance(s, str) else s["source"]
            src = secrets.get(sname, {}).get("file")
            if src is None:
                out.append(f"{name}: secret {sname} is not declared")
                continue
            paths[f"/run/secrets/{sname}"] = str((secrets_dir / Path(src).name) if secrets_dir else (base / src))
        for a in argv:
            val = a.split("=", 1)[1] if a.startswith("--") and "=" in a else a
            if val.startswith(("/scenarios/", "/run/secrets/")):
                host = host_argv([val], paths)[0]
                if host == val or not Path(host).is_file():
                    out.append(f"{name}: {val} is not a mounted file")
                elif host.endswith(".toml"):
                    from teleop.shared.core.config import load_scenario

                    try:
                        load_scenario(host)
                    except Exception as e:
                        out.append(f"{name}: scenario {val}: {e}")
        # the health check watches this very component through the same endpoint
        test = [str(t) for t in svc.get("healthcheck", {}).get("test", [])]
        if "/usr/local/lib/teleop/healthcheck.py" in test:
            hargs = test[test.index("/usr/local/lib/teleop/healthcheck.py") + 1 :]
            h = _healthcheck_parser().parse_args(hargs)
            if h.http:
                if name != "dashboard":
                    out.append(f"{name}: HTTP health check on a bus component")
            else:
                if h.role != name:
                    out.append(f"{name}: health check watches role {h.role}")
                if h.connect != args.connect:
                    out.append(f"{name}: health check connects to {h.connect}, the component to {args.connect}")
                if h.zenoh_config != getattr(args, "zenoh_config", None):
                    out.append(f"{name}: health check uses another --zenoh-config than the component")
                if h.rig != args.rig:
                    out.append(f"{name}: health check rig {h.rig} != {args.rig}")
        else:
            out.append(f"{name}: health check does not use docker/healthcheck.py")

    # -- recorder: a volume for runs/, finishes its file on `down`
    rec = services["recorder"]
    rec_args, _ = _teleop_parse([str(a) for a in rec.get("command", [])])
    targets = [str(v).split(":")[1] if isinstance(v, str) else v["target"] for v in rec.get("volumes", [])]
    out_dir = next((str(a).split("=", 1)[1] for a in rec.get("command", []) if str(a).startswith("--out=")), None)
    if out_dir is None or not any(out_dir == t or out_dir.startswith(t + "/") for t in targets):
        out.append(f"recorder: its --out ({out_dir}) must be on a volume ({targets})")
    if rec.get("stop_signal") not in ("SIGINT", "SIGTERM"):
        out.append("recorder: stop_signal must be one it handles (SIGINT/SIGTERM)")
    grace = str(rec.get("stop_grace_period", "10s"))
    if not grace.endswith("s") or float(grace[:-1]) < 30:
        out.append("recorder: stop_grace_period must leave time to finish the MCAP file (>= 30s)")
    if rec.get("restart") in ("always", "unless-stopped"):
        out.append("recorder: a restart policy that restarts after a clean exit would start a new file")
    if rec_args is None:
        out.append("recorder: command does not parse")
    if not rec.get("init"):
        out.append("recorder: needs init: true so the stop signal reaches teleop")

    # -- dashboard: port published and served on all interfaces of its container
    dash = services["dashboard"]
    dargs, _ = _teleop_parse([str(a) for a in dash.get("command", [])])
    ports = [str(p) for p in dash.get("ports", [])]
    if dargs is not None:
        if dargs.host != "0.0.0.0":
            out.append("dashboard: --host must be 0.0.0.0 inside its container to be reachable")
        if not any(p.rsplit(":", 1)[-1] == str(dargs.port) and p.split(":")[-2] == "8080" for p in ports):
            out.append(f"dashboard: port 8080 must be published to its --port {dargs.port}, got {ports}")
    return out


def _compose(*files: Path) -> dict[str, Any]:
    return load_compose(list(files), env={})


# --- the real files -------------------------------------------------------------------------------


def test_compose_file_is_valid() -> None:
    assert problems(_compose(COMPOSE)) == []


def test_dockerfile_is_valid() -> None:
    assert dockerfile_problems(DOCKER / "Dockerfile", ROOT, ROOT / ".dockerignore") == []
    # the image's health-check path is the one compose uses
    assert "COPY docker/healthcheck.py /usr/local/lib/teleop/healthcheck.py" in (DOCKER / "Dockerfile").read_text()


def test_scenario_is_chosen_by_environment() -> None:
    env = {"TELEOP_SCENARIO": "/scenarios/paper_loss2.toml", "TELEOP_RIG": "bench"}
    doc = load_compose([COMPOSE], env=env)
    assert problems(doc) == []
    for name in ("master", "slave", "channel"):
        assert doc["services"][name]["command"][1] == env["TELEOP_SCENARIO"]
        assert "--rig=bench" in doc["services"][name]["command"]
    bad = load_compose([COMPOSE], env={"TELEOP_SCENARIO": "/scenarios/nope.toml"})
    assert any("nope.toml is not a mounted file" in p for p in problems(bad))


def test_secure_profile_is_valid(tmp_path: Path) -> None:
    from teleop.shared.runtime.security import write_bundle

    b = write_bundle(tmp_path / "certs", mount="/run/secrets")
    doc = _compose(COMPOSE, SECURE)
    rconf_raw = json.loads(b.router_config.read_text())
    rconf = {
        "mode": rconf_raw["mode"],
        "listen": rconf_raw["listen"]["endpoints"],
        "multicast": rconf_raw["scouting"]["multicast"]["enabled"],
    }
    assert problems(doc, secrets_dir=b.out_dir, router_config=rconf) == []
    services = doc["services"]
    # every secret compose mounts is a file `teleop certs` writes
    for name, s in doc["secrets"].items():
        assert (b.out_dir / Path(s["file"]).name).is_file(), name
        assert Path(s["file"]).name == name
    # the router reads exactly what its generated config points at
    assert services["router"]["command"][:2] == ["-c", "/run/secrets/router.json5"]
    for path in re.findall(r'"(/run/secrets/[^"]+)"', b.router_config.read_text()):
        assert Path(path).name in services["router"]["secrets"], path
    # each component gets only its own key: never the CA key, the passwords or another role's key
    for name in TELEOP_SERVICES:
        mounted = set(services[name]["secrets"])
        page = {"operator.hash"} if name == "dashboard" else set()  # the hash, never the password
        assert mounted == {"ca.pem", f"{name}.pem", f"{name}.key", f"{name}.json5", *page}, name
        for path in re.findall(r'"(/run/secrets/[^"]+)"', b.client_configs[name].read_text()):
            assert Path(path).name in mounted, (name, path)
    assert "ca.key" not in doc["secrets"] and "operator-password.txt" not in doc["secrets"]
    # the dashboard's controls locked behind the operator password; its page only on the host's loopback
    assert "--operator-hash=/run/secrets/operator.hash" in services["dashboard"]["command"]
    assert services["dashboard"]["ports"] == ["127.0.0.1:8080:8080"]


# --- the validator finds planted defects ----------------------------------------------------------


def _plant(mutate: Callable[[dict[str, Any]], None]) -> list[str]:
    doc = copy.deepcopy(_compose(COMPOSE))
    mutate(doc)
    return problems(doc)


def _set_arg(svc: str, prefix: str, value: str) -> Callable[[dict[str, Any]], None]:
    def f(doc: dict[str, Any]) -> None:
        cmd = doc["services"][svc]["command"]
        cmd[:] = [value if str(a).startswith(prefix) else a for a in cmd]

    return f


@pytest.mark.parametrize(
    ("mutate", "expect"),
    [
        (lambda d: d["services"]["master"]["command"].__setitem__(0, "mastr"), "master: command must start"),
        (lambda d: d["services"]["slave"]["command"].append("--no-such-flag"), "slave: `teleop slave"),
        (_set_arg("channel", "--connect=", "--connect=tcp/router:7448"), "channel: --connect"),
        (_set_arg("recorder", "--connect=", "--connect=tcp/master:7447"), "recorder: --connect"),
        (_set_arg("dashboard", "--mode=", "--mode=peer"), "dashboard: --mode must be client"),
        (_set_arg("master", "/scenarios/", "/scenarios/missing.toml"), "master: /scenarios/missing.toml"),
        (lambda d: d["services"]["slave"].pop("healthcheck"), "slave: no health check"),
        (lambda d: d["services"]["router"]["command"].remove("--no-multicast-scouting"), "multicast"),
        (lambda d: d["services"]["router"].__setitem__("image", "eclipse/zenoh:0.11.0"), "image tag"),
        (lambda d: d["services"]["recorder"].__setitem__("restart", "always"), "recorder: a restart policy"),
        (lambda d: d["services"]["recorder"].__setitem__("stop_grace_period", "2s"), "stop_grace_period"),
        (lambda d: d["services"]["recorder"].__setitem__("volumes", []), "recorder: its --out"),
        (lambda d: d["services"]["dashboard"].__setitem__("ports", ["8081:8080"]), "dashboard: port 8080"),
        (_set_arg("channel", "--rig=", "--rig=other"), "channel: health check rig"),
        (lambda d: d["services"].pop("recorder"), "services missing"),
    ],
)
def test_validator_finds_defects(mutate: Callable[[dict[str, Any]], None], expect: str) -> None:
    found = _plant(mutate)
    assert any(expect in p for p in found), found


def test_dockerfile_validator_finds_defects(tmp_path: Path) -> None:
    text = (DOCKER / "Dockerfile").read_text()
    bad = tmp_path / "Dockerfile"
    bad.write_text(text.replace("USER teleop", "USER root").replace("COPY channel channel", "COPY chanel chanel"))
    found = dockerfile_problems(bad, ROOT, ROOT / ".dockerignore")
    assert any("USER" in p for p in found) and any("chanel" in p for p in found), found
    assert any("package channel (teleop/channel) is not copied" in p for p in found), found
    ignore = tmp_path / ".dockerignore"
    ignore.write_text((ROOT / ".dockerignore").read_text().replace("!shared/\n", ""))
    assert any("shared" in p for p in dockerfile_problems(DOCKER / "Dockerfile", ROOT, ignore))
    # the lock: left out of the context, or one install not constrained by it
    ignore.write_text((ROOT / ".dockerignore").read_text().replace("!requirements.lock\n", ""))
    found = dockerfile_problems(DOCKER / "Dockerfile", ROOT, ignore)
    assert "Dockerfile: COPY requirements.lock: excluded by .dockerignore" in found, found
    bad.write_text(
        text.replace("pip install -c requirements.lock -r /tmp/runtime.txt", "pip install -r /tmp/runtime.txt")
    )
    found = dockerfile_problems(bad, ROOT, ROOT / ".dockerignore")
    assert found == ["Dockerfile: `pip install -r /tmp/runtime.txt` must be constrained by -c requirements.lock"], found
