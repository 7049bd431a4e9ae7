"""``teleop certs --out DIR``: the secrets of the secure bus (TLS, passwords, access control).

Writes into DIR (default ``certs/``, git-ignored): a CA (``ca.pem``, ``ca.key``), the router's server
certificate for ``--server-name`` (``router.pem``, ``router.key``), one client certificate, key and
password per component (``<role>.pem``, ``<role>.key``), the router's password dictionary
(``passwords.txt``), the router's config (``router.json5``: TLS listen endpoint, mutual TLS, user/password,
access control), one config per component (``<role>.json5``) for ``--zenoh-config``, and the operator's
password for the dashboard's controls (``operator-password.txt``) with its hash (``operator.hash``, for
``teleop dashboard --operator-hash``).
"""

from __future__ import annotations

import argparse
from pathlib import Path, PurePosixPath

from teleop.shared.core.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="certs", metavar="DIR", help="where to write the files (default: certs)")
    p.add_argument(
        "--server-name",
        action="append",
        metavar="NAME",
        help="a DNS name or IP address clients use to reach the router; goes into its certificate "
        "(repeatable; default: router, localhost, 127.0.0.1)",
    )
    p.add_argument(
        "--rig",
        action="append",
        metavar="NAME",
        help="a rig the access control covers (repeatable; default: demo)",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="the router's listen endpoint written to router.json5 (repeatable; default: tls/0.0.0.0:7447)",
    )
    p.add_argument(
        "--mount",
        metavar="DIR",
        help="the path under which the processes see DIR (e.g. /run/secrets in the containers); "
        "default: the absolute path of DIR",
    )
    p.add_argument("--days", type=int, default=365, help="validity of the certificates (default: 365)")
    p.add_argument("--force", action="store_true", help="replace an existing CA and every secret in DIR")


def run(args: argparse.Namespace) -> int:
    from teleop.shared.runtime.security import write_bundle

    out = Path(args.out)
    if (out / "ca.pem").exists() and not args.force:
        raise UserError(f"{out}/ca.pem exists; pass --force to replace every secret in {out}")
    if args.days <= 0:
        raise UserError(f"--days: must be > 0, got {args.days}")
    for ep in args.listen or ():
        if not ep.startswith("tls/"):
            raise UserError(f"--listen {ep}: the secure router listens on tls/HOST:PORT only")
    from teleop.shared.runtime.session import check_rig

    for rig in args.rig or ():
        check_rig(rig)  # the access control would cover a rig no process accepts
    if args.mount is not None and not args.mount.startswith("/"):
        raise UserError(f"--mount {args.mount}: must be an absolute path (where the processes see DIR)")
    try:
        b = write_bundle(
            out,
            server_names=args.server_name or ("router", "localhost", "127.0.0.1"),
            rigs=args.rig or ("demo",),
            listen=args.listen or ("tls/0.0.0.0:7447",),
            mount=args.mount,
            days=args.days,
        )
    except OSError as e:
        raise UserError(f"cannot write {out}: {e}") from e
    print(f"wrote the secure-bus bundle to {b.out_dir} (keep it out of version control)")

    def seen(path: Path) -> str:  # a file of the bundle where the processes see it
        return str(PurePosixPath(args.mount) / path.name) if args.mount else str(path)

    if args.mount:
        print(f"  the processes see it under {args.mount}; the commands below name the files there")
    print(f"  router      teleop router --zenoh-config {seen(b.router_config)}   (or zenohd -c)")
    port = (args.listen or ("tls/0.0.0.0:7447",))[0].rpartition(":")[2]
    for role, path in b.client_configs.items():
        page = f" --operator-hash {seen(b.operator_hash)}" if role == "dashboard" else ""
        print(
            f"  {role:<11} teleop {'record' if role == 'recorder' else role} --mode client "
            f"--connect tls/<router>:{port} --zenoh-config {seen(path)}{page}"
        )
    print(f"  the dashboard's controls unlock with the password in {b.operator_password}")
    return 0
