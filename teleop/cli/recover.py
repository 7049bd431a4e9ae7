"""``teleop recover BROKEN.mcap -o FIXED.mcap``: rebuild a log whose writer was killed.

It says "complete" only when the source's summary was read intact and lists exactly the messages it
recovered; otherwise what it cannot know (a file without footer, a truncated or corrupt record, a
file another writer is writing now)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("broken", metavar="BROKEN.mcap", help="an MCAP file, possibly without summary or footer")
    p.add_argument("-o", "--out", metavar="FIXED.mcap", required=True, help="the complete file to write")


def run(args: argparse.Namespace) -> int:
    from teleop.recorder.node import recover
    from teleop.shared.core.errors import UserError, check_writable

    src, dst = Path(args.broken), Path(args.out)
    if not src.is_file():
        raise UserError(f"{src}: no such file")
    if src.resolve() == dst.resolve() or (dst.exists() and os.path.samefile(src, dst)):
        raise UserError("the output must be a different file")
    with open(src, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise UserError(f"{src}: not an MCAP file")
    check_writable(dst, "-o")
    rep = recover(src, dst)  # (an OSError writing it is a UserError already)
    if rep.complete:
        state = "complete (its summary lists exactly the messages recovered)"
    else:
        state = "not complete" + (f" ({rep.stopped_at})" if rep.stopped_at else "") + f": {rep.unknown}"
    print(f"source          {src}: {state}")
    print(f"recovered       {rep.messages} messages on {rep.channels} channels from {rep.chunks} chunks")
    print(f"written         {dst}")
    return 0
