"""``layered3d rerun RESULT_DIR [--out DIR]``: run the job a result recorded again.

``optimize`` records its job in ``result.json`` (every option given, on the command line or in
a ``--config`` file, with absolute paths, and the thread count). ``rerun`` runs that command
again with the same options and threads, into a new folder: the same layers, bit for bit.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from layered3d.commands import command_help
from layered3d.console import say
from layered3d.errors import UsageError, UserError
from layered3d.jobfile import Job, apply_job
from optimize.resultdir import RESULT_FILE, read_record


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``rerun`` subcommand."""
    p = sub.add_parser("rerun", help=command_help("rerun"),
                       description=__doc__)
    p.add_argument("result", metavar="RESULT_DIR", help="an optimize result directory")
    p.add_argument("--out", metavar="DIR",
                   help="where the new result goes (default: RESULT_DIR-rerun, or -rerun-2, … "
                        "where that exists)")
    p.set_defaults(func=run)


def recorded_job(result_dir: str | Path) -> Job:
    """The job recorded in ``result_dir/result.json``; ``UserError`` naming the file if there
    is none or it is malformed."""
    path = Path(result_dir) / RESULT_FILE
    record = read_record(path)
    if record.job is None:
        raise UserError(f"{path}: records no job (written by an older layered3d); run the "
                        "command again to get a result that can be rerun")
    return Job.from_dict(record.job, str(path))


def _free_name(base: Path) -> Path:
    candidate = base.with_name(base.name + "-rerun")
    n = 2
    while candidate.exists():
        candidate = base.with_name(f"{base.name}-rerun-{n}")
        n += 1
    return candidate


def run(args: argparse.Namespace) -> int:
    """Run ``rerun``."""
    import numba

    from layered3d.cli import build_parser, command_parser

    job = recorded_job(args.result)
    parser = build_parser(only=job.command)
    sub = command_parser(parser, job.command)
    if sub is None or job.command == "rerun":
        raise UserError(f"{args.result}: the recorded job runs {job.command!r}, which this "
                        "layered3d does not have")
    out = Path(args.out) if args.out else _free_name(Path(args.result).resolve())
    options = {**job.options, "out": str(out.resolve())}
    source = f"{Path(args.result) / RESULT_FILE} (job)"
    try:  # the recorded job is an input: what is wrong with it is a runtime error
        apply_job(sub, options, dict.fromkeys(options, source), job.command)
    except UsageError as exc:
        raise UserError(str(exc)) from None
    available = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set via globals()
    numba.set_num_threads(min(job.threads or available, available))
    if job.threads is not None and job.threads > available:
        say(f"note: the job ran on {job.threads} threads, this machine has {available}: "
              "float sums may differ in their last bits")
    new_args = parser.parse_args([job.command])
    new_args.job = Job(job.command, options, numba.get_num_threads())
    shown = " ".join(f"{k}={v!r}" for k, v in job.options.items() if k != "out")
    say(f"rerun of {args.result}: layered3d {job.command} {shown} → {out}")
    try:
        return int(new_args.func(new_args) or 0)
    except UsageError as exc:  # an option of the recorded job refused
        raise UserError(f"{source}: {exc}") from None
