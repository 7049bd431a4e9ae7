"""``teleop plot LOG.mcap -o FIG.png [--rig RIG]``: one overview figure of a log.

Positions q_m/q_s per joint, tracking error, the waves before and after the channel (u_m vs u_s,
v_s vs v_m), L(t), and the channel's energy E_ch with what the loss stage generated
(:func:`teleop.analysis.plotting.log_overview`). Rendered with Agg: no display needed.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

from teleop.shared.core.errors import UserError, check_writable

FORMATS = (".png", ".svg", ".pdf")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from teleop.cli.rig_args import number

    p.add_argument("log", metavar="LOG.mcap", help="an MCAP log written by teleop sim or the live recorder")
    p.add_argument("-o", "--out", required=True, metavar="FIG.png", help="the PNG to write")
    p.add_argument("--rig", help="which rig to plot (needed only if the log holds several)")
    p.add_argument("--dpi", type=number(10, 1200, integer=True), default=110, help="PNG resolution (default 110)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr (shown only on a terminal)")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from teleop.analysis.plotting import log_overview, save
    from teleop.cli.progress import Progress
    from teleop.shared.log.logdata import CONTRACT_TOPICS, load_log

    if Path(args.out).suffix.lower() not in FORMATS:
        raise UserError(f"-o {args.out}: must end in {' | '.join(FORMATS)}")
    check_writable(args.out, "-o")
    with Progress(args.quiet) as progress:
        bar = progress.task(f"reading {args.log} (chunks)", None)
        log = load_log(args.log, progress=lambda done, total: bar.update(done, total=total))
        bar.done()
    rigs = log.select_rigs(args.rig)
    if not rigs:
        raise UserError(f"{args.log}: no topic of the data contract (teleop/<rig>/...) in this log")
    if len(rigs) > 1:
        raise UserError(f"{args.log}: several rigs ({', '.join(r.name for r in rigs)}); choose one with --rig")
    rig = rigs[0]
    present = [n for n in CONTRACT_TOPICS if rig.get(n) is not None]
    meta = log.metadata.get("teleop", {})
    scenario = f", scenario {meta['scenario']}" if meta.get("scenario") else ""
    try:
        with warnings.catch_warnings():  # numpy's overflow warnings on such values: the error says it
            warnings.simplefilter("ignore", RuntimeWarning)
            fig = log_overview(rig, title=f"{log.path.name} — rig {rig.name}{scenario}")
            out = save(fig, args.out, dpi=args.dpi)
    except OSError as e:
        raise UserError(f"-o {args.out}: cannot write: {e.strerror or e}") from None
    except (ValueError, OverflowError, np.linalg.LinAlgError) as e:  # matplotlib on values near ±1e308
        reason = (str(e) or type(e).__name__).splitlines()[0][:100]
        raise UserError(f"{args.log}: cannot draw this log (values too large to plot?): {reason}") from None
    missing = [n for n in CONTRACT_TOPICS if n not in present]
    print(f"{out}  (rig {rig.name}" + (f"; not in the log: {', '.join(missing)}" if missing else "") + ")")
    return 0
