"""What a workbench job runs in its own process: an optimize job spec, or a command line.

The child writes its console output to the job's log and sends events to the server through a
multiprocessing queue: ``{"t": "plan", ...}``, ``{"t": "stage", "text"}``, ``{"t": "step",
"i", "s", "psnr", "rmse", "n"}`` after every solver iteration (``n``: the iterations the
solve takes at most), ``{"t": "progress", "i", "n", "s", "text", "done", "total", "unit",
"counts"}`` heartbeats within a long iteration (``lsq``; at most two a second, never part of
the history), then ``{"t": "done", ...}`` or ``{"t": "error", "message"}``. The request
handlers never solve in the server process: a slow or crashing job cannot stall or take down
the page.
"""

from __future__ import annotations

import os
import sys
import traceback
from typing import Any

from layered3d import console
from layered3d.errors import REPORTED_ERRORS, error_text


def _redirect(log_path: str) -> None:
    """Send this process's stdout and stderr (Python's and native code's) to ``log_path``."""
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    sys.stdout = open(1, "w", buffering=1, encoding="utf-8", closefd=False)  # noqa: SIM115
    sys.stderr = open(2, "w", buffering=1, encoding="utf-8", closefd=False)  # noqa: SIM115


def _optimize(payload: dict, send, cancel) -> dict:
    from layered3d.commands.optimize_cmd import run_job
    from layered3d.jobfile import Job
    from layered3d.progress import progress_text
    from layered3d.spec import JobSpec

    options = dict(payload["options"])
    options["out"] = payload["out"]
    spec = JobSpec.from_options(options, "optimize", where="form",
                                job=Job("optimize", dict(options)))

    seen: list[int] = []

    def observer(step) -> None:
        send({"t": "step", "i": step.iteration, "s": round(step.seconds, 4),
              "psnr": round(step.psnr_db, 4), "rmse": round(step.rmse, 6), "n": step.iterations})
        if not seen and cancel is not None and cancel.is_set():
            seen.append(step.iteration)  # the solver stops at this iterate (it checks next)
            send({"t": "stage", "text": f"cancel seen at iteration {step.iteration}"})

    def on_progress(p) -> None:
        send({"t": "progress", "i": p.iteration, "n": p.iterations, "s": round(p.seconds, 4),
              "text": progress_text(p), "done": p.done, "total": p.total, "unit": p.unit,
              "counts": dict(p.counts)})

    def on_plan(plan) -> None:
        send({"t": "plan", "plan": plan.to_dict()})

    metrics = run_job(spec, observer=observer, cancel=cancel,
                      on_stage=lambda text: send({"t": "stage", "text": text}), on_plan=on_plan,
                      on_progress=on_progress)
    keep = ("psnr_as_printed_db", "psnr_model_db", "psnr_as_printed_srgb_db", "iterations",
            "seconds", "total_seconds", "stopped_by", "solver_model")
    done = {k: metrics[k] for k in keep if k in metrics}
    if seen:
        done["cancel_seen_at"] = seen[0]
    return done


def _command(payload: dict, send, cancel) -> dict:
    """A command line (``["check-alignment", ...]``) run as ``layered3d`` runs it."""
    from layered3d.cli import build_parser

    argv = [str(a) for a in payload["argv"]]
    args = build_parser().parse_args(argv)
    args.job = None
    send({"t": "stage", "text": f"layered3d {argv[0]}"})
    code = int(args.func(args) or 0)
    if code:
        raise RuntimeError(f"layered3d {argv[0]} exited with code {code}")
    return {"exit_code": code}


KINDS = {"optimize": _optimize, "command": _command}


def job_main(kind: str, payload: dict[str, Any], queue, cancel, log_path: str) -> None:
    """Entry point of a job process (``multiprocessing`` target).

    Never raises: the outcome, error included, goes to ``queue`` as the last event.
    """
    _redirect(log_path)

    def send(event: dict) -> None:
        queue.put(event)

    send({"t": "stage", "text": "started: reading the input and planning"})
    with console.configured(0):
        try:
            outcome = KINDS[kind](payload, send, cancel)
        except REPORTED_ERRORS as exc:
            print(f"layered3d workbench job: error: {error_text(exc)}", file=sys.stderr)
            send({"t": "error", "message": error_text(exc), "field": _field_of(exc)})
        except KeyboardInterrupt:  # Ctrl-C in the terminal reaches the jobs too
            send({"t": "error", "message": "interrupted (Ctrl-C)"})
        except SystemExit as exc:  # argparse refused the command line
            send({"t": "error", "message": f"the command line was refused (exit {exc.code}); "
                                           "see the job's log"})
        except BaseException as exc:  # a crash is reported, not raised
            traceback.print_exc()
            send({"t": "error", "message": f"{type(exc).__name__}: {exc}".strip()})
        else:
            send({"t": "done", **outcome})
    sys.stdout.flush()
    sys.stderr.flush()


def _field_of(exc: BaseException) -> str | None:
    from layered3d.workbench.errors import field_of

    return field_of(str(exc))
