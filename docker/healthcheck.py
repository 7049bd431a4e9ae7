"""Container health check: is this component alive *on the bus*, as the others see it?

    healthcheck.py --connect tcp/router:7447 [--zenoh-config FILE] [--rig demo] ROLE
    healthcheck.py --http http://127.0.0.1:8080/

Bus mode opens a short client session through the router and asks for the component's liveliness
token ``teleop/<rig>/alive/<role>`` (docs/contract.md): healthy means the process is running, connected
to the router and not wedged. HTTP mode fetches a page (the dashboard). Exit 0 healthy, 1 not.
"""

from __future__ import annotations

import argparse
import json
import sys
import urllib.request


def _bus(args: argparse.Namespace) -> bool:
    import zenoh

    conf = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    with zenoh.open(conf) as session:
        key = f"teleop/{args.rig}/alive/{args.role}"
        replies = session.liveliness().get(key, timeout=args.timeout_s)
        return any(r.ok is not None for r in replies)


def _http(url: str, timeout_s: float) -> bool:
    with urllib.request.urlopen(url, timeout=timeout_s) as resp:
        return bool(200 <= resp.status < 400)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("role", nargs="?", help="master | slave | channel | recorder | dashboard")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--zenoh-config", metavar="FILE")
    p.add_argument("--rig", default="demo")
    p.add_argument("--http", metavar="URL")
    p.add_argument("--timeout-s", type=float, default=3.0)
    return p


def main(argv: list[str] | None = None) -> int:
    p = build_parser()
    args = p.parse_args(argv)
    try:
        if args.http:
            ok = _http(args.http, args.timeout_s)
        elif args.role and args.connect:
            ok = _bus(args)
        else:
            p.error("give ROLE and --connect, or --http URL")
    except Exception as e:  # a health check reports, it never raises
        print(f"unhealthy: {e}", file=sys.stderr)
        return 1
    print("healthy" if ok else "unhealthy")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
