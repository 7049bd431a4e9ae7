"""The secure bus: a CA and per-component certificates, passwords, and the router's access control.

Who may do what on ``teleop/<rig>/...`` (deny by default; the router enforces it):

| role | may publish (``channel`` is the relay) | answers queries on | may query |
|---|---|---|---|
| ``master`` | ``master/wave``, ``master/state``, ``epoch``, ``events`` | ``epoch`` | ``recorder/ack`` |
| ``slave`` | ``slave/wave``, ``slave/state``, ``events`` | ``epoch`` | ``recorder/ack`` |
| ``channel`` | ``channel/to_slave``, ``channel/to_master``, ``channel/stats``, | ``epoch``, | ``recorder/ack`` |
| | ``channel/settings``, ``events`` | ``channel/set`` | |
| ``dashboard`` | ``channel/set``, ``operator`` | | ``channel/set`` |
| ``recorder`` | ``recorder/status``, ``events`` | ``recorder/ack`` | |

The slave and the relay answer ``epoch`` queries too (shared/runtime/epoch.py: followers serve the epoch, so
a restarted master rejoins the running rig); only the master puts it. ``channel/set`` is a put or a
query whose reply is the relay's resulting settings (docs/live.md). Every role may subscribe to
``teleop/<rig>/**``, query ``teleop/<rig>/epoch``, declare its own liveliness token
``teleop/<rig>/alive/<role>`` and watch the others'; the master, the slave and the relay also ask and
answer on their own ``claim/<role>`` (shared/runtime/bus.py ``Bus.claim_role``: two started at once agree on
one). A component is identified by *both* its user name (zenoh ``usrpwd``) and the common name of its
client certificate (mutual TLS): a stolen password without the key, or a key without the password, is
refused.

The dashboard's page is not on the bus: its controls need the operator's password, which the bundle
holds in ``operator-password.txt`` (for the person) and, as a salted scrypt hash, in ``operator.hash``
(for ``teleop dashboard --operator-hash``; dashboard/access.py checks it).

Pure data in, pure data out: the functions here build dictionaries (zenoh JSON5 configs), PEM bytes and
password hashes; ``write_bundle`` is the only one that touches the file system.
"""

from __future__ import annotations

import base64
import datetime as dt
import hashlib
import hmac
import ipaddress
import json
import secrets
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teleop.shared.core.messages import ROLES
from teleop.shared.runtime.recorder_ack import KEY as ACK

__all__ = [
    "ROLES",
    "Bundle",
    "Rights",
    "access_control",
    "check_password",
    "check_password_hash",
    "client_config",
    "hash_password",
    "rights",
    "router_config",
    "write_bundle",
]

# Message kinds of zenoh 1.x access control (``access_control/rules/*/messages``).
_PUT = ["put", "delete"]


@dataclass(frozen=True)
class Rights:
    """What one role may do on the bus; key expressions are relative to ``teleop/<rig>/``."""

    publish: tuple[str, ...]
    queryable: tuple[str, ...] = ()  # keys it answers queries on
    ask: tuple[str, ...] = ()  # keys it may query (besides ``epoch``, which every role may)
    claim: bool = False  # one per rig: asks and answers on ``claim/<role>`` (shared/runtime/bus.py)


def rights(role: str) -> Rights:
    """The rights of one role (the table in the module docstring)."""
    table = {
        "master": Rights(
            ("master/wave", "master/state", "epoch", "events"), queryable=("epoch",), ask=(ACK,), claim=True
        ),
        "slave": Rights(("slave/wave", "slave/state", "events"), queryable=("epoch",), ask=(ACK,), claim=True),
        "channel": Rights(
            ("channel/to_slave", "channel/to_master", "channel/stats", "channel/settings", "events"),
            queryable=("epoch", "channel/set"),
            ask=(ACK,),
            claim=True,
        ),
        "dashboard": Rights(("channel/set", "operator"), ask=("channel/set",)),
        # its 1 Hz status; "bad payloads" events; which `stopped` events it has (recorder_ack.py)
        "recorder": Rights(("recorder/status", "events"), queryable=(ACK,)),
    }
    if role not in table:
        raise ValueError(f"unknown role {role!r} (one of {', '.join(ROLES)})")
    return table[role]


def _rule(rule_id: str, flow: str, messages: list[str], keys: Iterable[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": list(keys),
    }


def access_control(rigs: Sequence[str] = ("demo",), roles: Sequence[str] = ROLES) -> dict[str, Any]:
    """The router's ``access_control`` section: deny by default, one subject and policy per role.

    The router sees a publication from a client as *ingress* and forwards it to each subscriber as
    *egress*: a publisher needs ingress ``put`` on its keys, a subscriber ingress ``declare_subscriber``
    and egress ``put``. A publisher must also hear of the subscribers (egress ``declare_subscriber``),
    or zenoh's writer-side filtering drops its puts before they leave; a subscription to
    ``teleop/<rig>/**`` (the recorder's) only matches a rule on that same key expression, not one on a
    key inside it, so every role hears of every subscription in the rig. Queries mirror this: the
    asker needs ingress ``query`` and egress ``reply`` (and egress ``declare_queryable``, to hear of the
    queryable); the one that answers needs ingress ``declare_queryable`` and ``reply`` and egress
    ``query``. Everything not allowed here (including the admin space ``@/**``) is dropped.
    """
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    everything = [f"teleop/{rig}/**" for rig in rigs]
    alive = [f"teleop/{rig}/alive/**" for rig in rigs]
    epoch = [f"teleop/{rig}/epoch" for rig in rigs]
    # Shared by every role: read the whole rig, ask for the epoch, watch liveliness.
    rules += [
        _rule("read-in", "ingress", ["declare_subscriber"], everything),
        _rule("read-out", "egress", ["put", "delete", "declare_subscriber"], everything),
        _rule("query-in", "ingress", ["query"], epoch),
        _rule("query-out", "egress", ["reply", "declare_queryable"], epoch),
        _rule("alive-in", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], alive),
        _rule("alive-out", "egress", ["liveliness_token", "reply"], alive),
    ]
    for role in roles:
        r = rights(role)
        ids = ["read-in", "read-out", "query-in", "query-out", "alive-in", "alive-out"]
        own = [f"teleop/{rig}/alive/{role}" for rig in rigs]
        rules.append(_rule(f"{role}-token", "ingress", ["liveliness_token"], own))
        ids.append(f"{role}-token")
        if r.publish:
            keys = [f"teleop/{rig}/{k}" for rig in rigs for k in r.publish]
            rules.append(_rule(f"{role}-publish", "ingress", list(_PUT), keys))
            ids.append(f"{role}-publish")
        serve = [*r.queryable, *([f"claim/{role}"] if r.claim else [])]
        ask = [*r.ask, *([f"claim/{role}"] if r.claim else [])]
        if serve:
            keys = [f"teleop/{rig}/{k}" for rig in rigs for k in serve]
            rules.append(_rule(f"{role}-serve-in", "ingress", ["declare_queryable", "reply"], keys))
            rules.append(_rule(f"{role}-serve-out", "egress", ["query"], keys))
            ids += [f"{role}-serve-in", f"{role}-serve-out"]
        if ask:
            keys = [f"teleop/{rig}/{k}" for rig in rigs for k in ask]
            rules.append(_rule(f"{role}-ask-in", "ingress", ["query"], keys))
            rules.append(_rule(f"{role}-ask-out", "egress", ["reply", "declare_queryable"], keys))
            ids += [f"{role}-ask-in", f"{role}-ask-out"]
        subjects.append({"id": role, "usernames": [role], "cert_common_names": [role]})
        policies.append({"id": role, "rules": ids, "subjects": [role]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    secrets_dir: str,
    listen: Sequence[str] = ("tls/0.0.0.0:7447",),
    rigs: Sequence[str] = ("demo",),
) -> dict[str, Any]:
    """A router that accepts only mutual-TLS sessions with a known user and password, and enforces
    ``access_control(rigs)``. ``secrets_dir`` is where the router process finds the bundle's files."""
    d = secrets_dir.rstrip("/")
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "protocols": ["tls"],
                "tls": {
                    "root_ca_certificate": f"{d}/ca.pem",
                    "listen_certificate": f"{d}/router.pem",
                    "listen_private_key": f"{d}/router.key",
                    "enable_mtls": True,
                },
            },
            "auth": {"usrpwd": {"dictionary_file": f"{d}/passwords.txt"}},
        },
        "access_control": access_control(rigs),
        # zenohd's REST admin API on the container's loopback only, for the compose health check
        # (a Python router ignores plugins)
        "plugins": {"rest": {"http_port": "127.0.0.1:8000"}},
    }


def client_config(role: str, password: str, secrets_dir: str) -> dict[str, Any]:
    """The part of a component's session config that authenticates it: its certificate and key
    (mutual TLS), the CA that signed the router's certificate, and its user name and password.
    Endpoints stay on the command line (``--connect tls/ROUTER:7447``)."""
    d = secrets_dir.rstrip("/")
    return {
        "transport": {
            "link": {
                "tls": {
                    "root_ca_certificate": f"{d}/ca.pem",
                    "connect_certificate": f"{d}/{role}.pem",
                    "connect_private_key": f"{d}/{role}.key",
                    "enable_mtls": True,
                },
            },
            "auth": {"usrpwd": {"user": role, "password": password}},
        },
    }


# --- the operator's password (the dashboard's controls) ----------------------------------------

# scrypt (RFC 7914) at N = 2^14, r = 8: 16 MiB and ~50 ms per check here, so a stolen hash file is
# slow to attack, and a check is cheap enough for a person who types the password once.
SCRYPT_N, SCRYPT_R, SCRYPT_P = 2**14, 8, 1


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).decode().rstrip("=")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _scrypt(password: str, salt: bytes, n: int, r: int, p: int) -> bytes:
    return hashlib.scrypt(password.encode(), salt=salt, n=n, r=r, p=p, maxmem=256 * n * r + (1 << 20), dklen=32)


def hash_password(password: str, salt: bytes | None = None) -> str:
    """``scrypt$N$r$p$salt$key`` (salt and key in unpadded URL-safe base64), the form ``check_password``
    reads; a random 16-byte salt unless one is given."""
    salt = secrets.token_bytes(16) if salt is None else salt
    key = _scrypt(password, salt, SCRYPT_N, SCRYPT_R, SCRYPT_P)
    return f"scrypt${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(key)}"


def _parse_hash(encoded: str) -> tuple[int, int, int, bytes, bytes]:
    parts = encoded.strip().split("$")
    if len(parts) != 6 or parts[0] != "scrypt":
        raise ValueError("not a password hash of `teleop certs` (scrypt$N$r$p$salt$key)")
    try:
        n, r, p = (int(x) for x in parts[1:4])
        salt, key = _unb64(parts[4]), _unb64(parts[5])
    except ValueError as e:
        raise ValueError(f"not a password hash of `teleop certs` ({e})") from None
    # bounds that keep one check below ~1 GiB and a few seconds, whatever the file says
    if not (n >= 2 and n & (n - 1) == 0 and n <= 2**20 and 1 <= r <= 32 and 1 <= p <= 16 and n * r <= 2**22):
        raise ValueError(f"scrypt parameters N={n}, r={r}, p={p} are out of range")
    if len(salt) < 8 or len(key) != 32:
        raise ValueError("salt or key of the wrong length")
    return n, r, p, salt, key


def check_password_hash(encoded: str) -> None:
    """ValueError, naming what is wrong, unless ``encoded`` is a hash ``check_password`` can use."""
    _parse_hash(encoded)


def check_password(password: str, encoded: str) -> bool:
    """Whether ``password`` is the one ``encoded`` (from ``hash_password``) was made from. The keys are
    compared in constant time (``hmac.compare_digest``). ValueError if ``encoded`` is malformed."""
    n, r, p, salt, key = _parse_hash(encoded)
    return hmac.compare_digest(_scrypt(password, salt, n, r, p), key)


# --- certificates (the `cryptography` package) -------------------------------------------------


def _key() -> Any:
    from cryptography.hazmat.primitives.asymmetric import ec

    return ec.generate_private_key(ec.SECP256R1())


def _key_pem(key: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return bytes(
        key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )


def _cert(
    subject_cn: str,
    key: Any,
    issuer_cn: str,
    issuer_key: Any,
    days: int,
    *,
    ca: bool = False,
    server_names: Sequence[str] = (),
    client: bool = False,
) -> Any:
    """A certificate for ``key`` signed by ``issuer_key``, with the extensions RFC 5280 asks for (what
    ``openssl verify -x509_strict`` checks): a Subject Key Identifier on every certificate; on the CA
    (self-signed) BasicConstraints CA:TRUE (critical) and KeyUsage keyCertSign, cRLSign; on a leaf
    CA:FALSE, the issuer's Authority Key Identifier, KeyUsage digitalSignature (ECDSA keys: TLS signs
    with them, the key exchange is ephemeral) and ExtendedKeyUsage serverAuth or clientAuth."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = dt.datetime.now(dt.UTC)
    b = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject_cn)]))
        .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer_cn)]))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=ca,
                crl_sign=ca,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
    )
    if not ca:
        b = b.add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(issuer_key.public_key()), critical=False)
        usages = [ExtendedKeyUsageOID.CLIENT_AUTH] if client else [ExtendedKeyUsageOID.SERVER_AUTH]
        b = b.add_extension(x509.ExtendedKeyUsage(usages), critical=False)
    if server_names:
        alt: list[x509.GeneralName] = []
        for name in server_names:
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(name)))
            except ValueError:
                alt.append(x509.DNSName(name))
        b = b.add_extension(x509.SubjectAlternativeName(alt), critical=False)
    return b.sign(issuer_key, hashes.SHA256())


def _cert_pem(cert: Any) -> bytes:
    from cryptography.hazmat.primitives import serialization

    return bytes(cert.public_bytes(serialization.Encoding.PEM))


@dataclass(frozen=True)
class Bundle:
    """What ``write_bundle`` wrote (paths inside ``out_dir``)."""

    out_dir: Path
    router_config: Path
    client_configs: dict[str, Path]
    operator_password: Path  # the page's password, for the person at the controls
    operator_hash: Path  # its scrypt hash, for ``teleop dashboard --operator-hash``


def _write(path: Path, data: bytes, mode: int = 0o600) -> None:
    path.write_bytes(data)
    path.chmod(mode)


def write_bundle(
    out_dir: str | Path,
    *,
    server_names: Sequence[str] = ("router", "localhost", "127.0.0.1"),
    rigs: Sequence[str] = ("demo",),
    listen: Sequence[str] = ("tls/0.0.0.0:7447",),
    mount: str | None = None,
    days: int = 365,
    roles: Sequence[str] = ROLES,
) -> Bundle:
    """Generate a CA, the router's server certificate (for ``server_names``), one client certificate
    and password per role, the router's password dictionary, the zenoh config files, and the
    operator's password for the dashboard's controls with its hash.

    ``mount`` is where the processes will see ``out_dir`` (``/run/secrets`` in the containers);
    by default the absolute path of ``out_dir``. Private keys and passwords are written 0600, and the
    directory 0700: nothing here belongs in version control."""
    out = Path(out_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    where = mount or str(out)
    ca_key = _key()
    ca_cn = "teleop CA"
    ca = _cert(ca_cn, ca_key, ca_cn, ca_key, days, ca=True)
    _write(out / "ca.pem", _cert_pem(ca), 0o644)
    _write(out / "ca.key", _key_pem(ca_key))
    rkey = _key()
    rcert = _cert("router", rkey, ca_cn, ca_key, days, server_names=server_names)
    _write(out / "router.pem", _cert_pem(rcert), 0o644)
    _write(out / "router.key", _key_pem(rkey))
    passwords: dict[str, str] = {}
    clients: dict[str, Path] = {}
    for role in [*roles]:
        key = _key()
        cert = _cert(role, key, ca_cn, ca_key, days, client=True)
        _write(out / f"{role}.pem", _cert_pem(cert), 0o644)
        _write(out / f"{role}.key", _key_pem(key))
        passwords[role] = secrets.token_urlsafe(24)
        clients[role] = out / f"{role}.json5"
        _write(clients[role], json.dumps(client_config(role, passwords[role], where), indent=2).encode())
    _write(out / "passwords.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()).encode())
    rconf = out / "router.json5"
    _write(rconf, json.dumps(router_config(where, listen, rigs), indent=2).encode())
    operator = secrets.token_urlsafe(12)  # typed by a person: 16 characters, 96 random bits
    _write(out / "operator-password.txt", f"{operator}\n".encode())
    _write(out / "operator.hash", f"{hash_password(operator)}\n".encode())
    return Bundle(out, rconf, clients, out / "operator-password.txt", out / "operator.hash")
