"""Background jobs of the workbench: a queue, one process per job, events, cancel, records.

Jobs run one at a time (a solve already uses every core) in their own process (forked by a
``multiprocessing`` fork server that has imported the pipeline once, :func:`job_context`: no
thread of the server is forked, and a job starts without seconds of imports), in the order
they were submitted. Each job's events (:mod:`layered3d.workbench.worker`) are kept
in memory while the server runs and written with its record to ``jobs/ID.json`` whenever its
state changes, so finished jobs are listed again after a restart. Cancelling a queued job
drops it; cancelling a running one sets its event, and the solve stops after the iteration in
progress (``lsq``: within it) and writes the layers reached. :meth:`JobManager.shutdown`
(Ctrl-C) cancels every job, waits a few seconds and terminates what is left: the staged result
folders of :func:`layered3d.outputs.output_folder` make a killed job leave no partial result.
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import queue as queue_mod
import secrets
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from layered3d.workbench.workspace import Workspace
from optimize.atomic import write_json

log = logging.getLogger(__name__)

#: Job states; the last three are final.
STATES = ("queued", "running", "done", "failed", "cancelled")
FINAL = frozenset(STATES[2:])


#: Modules a job process needs, imported once by the fork server (not again for every job).
PRELOAD = ["layered3d.workbench.worker", "layered3d.commands.optimize_cmd"]


def job_context():
    """The multiprocessing context of job processes: a fork server that has imported
    :data:`PRELOAD` (a job starts without seconds of imports; the server's own threads are
    never forked) where the platform has one, else ``spawn``."""
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        return ctx
    return mp.get_context("spawn")


@dataclass
class Job:
    """One job and what it reported.

    Attributes
    ----------
    id, kind, title
        Identifier (``jobs/ID.json``), worker kind (``optimize`` or ``command``), what the
        page shows.
    payload
        What the worker runs (options and result folder, or a command line).
    state
        One of :data:`STATES`.
    output
        ``(workspace folder, name)`` the job writes, e.g. ``("results", "glass-1")``.
    events
        Everything the worker sent, in order.
    error
        The one-line error of a failed job.
    created, started, ended
        Unix times.
    plan
        ``{"iterations", "time_budget", "target_psnr"}`` of a solve (the chart's ETA).
    """

    id: str
    kind: str
    title: str
    payload: dict[str, Any]
    output: tuple[str, str] | None = None
    state: str = "queued"
    events: list[dict] = field(default_factory=list)
    error: str | None = None
    error_field: str | None = None
    created: float = field(default_factory=time.time)
    started: float | None = None
    ended: float | None = None
    plan: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict:
        """The record without its events (the job list)."""
        # not asdict(): it would deep-copy every event (the list is polled every 2 s)
        d = {f.name: getattr(self, f.name) for f in fields(self)
             if f.name not in ("events", "payload")}
        d["plan"] = dict(self.plan)
        d["output"] = list(self.output) if self.output else None
        d["event_count"] = len(self.events)
        # one walk from the end, no copy: a long solve has hundreds of thousands of events,
        # the list is polled (events are only appended, so the first n stay put)
        events, n = self.events, len(self.events)
        last_step = latest = stage = None
        for k in range(n - 1, -1, -1):
            e = events[k]
            kind = e.get("t")
            if kind in ("step", "progress"):
                latest = latest or e
                if kind == "step" and last_step is None:
                    last_step = e
            elif kind == "stage" and stage is None:
                stage = e["text"]
            if last_step is not None and stage is not None:
                break
        d["last_step"] = last_step
        # a heartbeat within the iteration under way (none once that iteration has ended)
        under_way = self.state == "running" and latest is not None and latest["t"] == "progress"
        d["last_progress"] = latest if under_way else None
        d["stage"] = stage
        return d


class JobManager:
    """Runs :class:`Job` s of a workspace, one at a time, each in its own process.

    Parameters
    ----------
    workspace
        Where job records and logs go.
    on_change
        Called (from a worker thread) with a job whenever it gains events or a state.
    """

    def __init__(self, workspace: Workspace,
                 on_change: Callable[[Job], None] | None = None) -> None:
        self.workspace = workspace
        self.jobs: dict[str, Job] = {}
        self._queue: list[str] = []
        self._cancel: dict[str, Any] = {}
        self._process: dict[str, Any] = {}
        self._lock = threading.RLock()
        self._wake = threading.Condition(self._lock)
        self._closing = False
        self._ctx = job_context()
        self._on_change = on_change
        self._load_records()
        self._thread = threading.Thread(target=self._run_queue, name="workbench-jobs",
                                        daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ records

    def _record_path(self, job_id: str):
        return self.workspace.folder("jobs") / f"{job_id}.json"

    def log_path(self, job_id: str):
        """The job's console log."""
        return self.workspace.folder("jobs") / f"{job_id}.log"

    def _save(self, job: Job) -> None:
        d = asdict(job)
        d["output"] = list(job.output) if job.output else None
        try:
            write_json(self._record_path(job.id), d)
        except OSError as exc:  # a full disk must not stop the server
            log.warning("could not write the record of job %s: %s", job.id, exc)

    def _load_records(self) -> None:
        for path in sorted(self.workspace.folder("jobs").glob("*.json")):
            try:
                d = json.loads(path.read_text(encoding="utf-8"))
                d["output"] = tuple(d["output"]) if d.get("output") else None
                job = Job(**d)
            except (OSError, ValueError, TypeError) as exc:
                log.warning("job record %s unreadable, left out: %s", path.name, exc)
                continue
            if job.state not in FINAL:  # the server stopped while it was queued or running
                job.state = "cancelled"
                job.error = "the workbench stopped before this job ended"
            self.jobs[job.id] = job

    def _changed(self, job: Job, save: bool = False) -> None:
        if save:
            self._save(job)
        with self._wake:
            self._wake.notify_all()
        if self._on_change is not None:
            self._on_change(job)

    # ------------------------------------------------------------------ API

    def submit(self, kind: str, title: str, payload: dict[str, Any],
               output: tuple[str, str] | None = None, plan: dict | None = None) -> Job:
        """Queue a job; returns it (state ``queued``)."""
        if self._closing:
            raise RuntimeError("the workbench is stopping")
        job_id = time.strftime("%Y%m%d-%H%M%S-") + secrets.token_hex(3)
        job = Job(job_id, kind, title, payload, output=output, plan=plan or {})
        with self._lock:
            self.jobs[job_id] = job
            self._queue.append(job_id)
        self._changed(job, save=True)
        return job

    def get(self, job_id: str) -> Job | None:
        """The job ``job_id`` (``None`` if there is none)."""
        with self._lock:
            return self.jobs.get(job_id)

    def list(self) -> list[Job]:
        """Every job, newest first."""
        with self._lock:
            return sorted(self.jobs.values(), key=lambda j: j.created, reverse=True)

    def cancel(self, job_id: str) -> bool:
        """Cancel a queued or running job; ``False`` if it had already ended."""
        with self._lock:
            job = self.jobs.get(job_id)
            if job is None or job.state in FINAL:
                return False
            if job.state == "queued":
                self._queue.remove(job_id)
                job.state = "cancelled"
                job.ended = time.time()
                self._changed(job, save=True)
                return True
            event = self._cancel.get(job_id)
            if event is not None:
                event.set()
            job.events.append({"t": "stage", "text": "cancelling: the solve stops at its next check"})
        self._changed(job)
        return True

    def wait(self, job_id: str, timeout: float | None = None) -> Job | None:
        """Block until ``job_id`` ends or ``timeout`` passes; returns the job."""
        end = None if timeout is None else time.monotonic() + timeout
        with self._wake:
            while True:
                job = self.jobs.get(job_id)
                if job is None or job.state in FINAL:
                    return job
                left = None if end is None else end - time.monotonic()
                if left is not None and left <= 0:
                    return job
                self._wake.wait(0.5 if left is None else min(left, 0.5))

    def shutdown(self, grace: float = 5.0) -> None:
        """Cancel every job, wait up to ``grace`` seconds, terminate what is still running."""
        with self._lock:
            self._closing = True
            for job_id in list(self._queue):
                job = self.jobs[job_id]
                job.state, job.ended = "cancelled", time.time()
                job.error = "the workbench stopped before this job started"
                self._save(job)
            self._queue.clear()
            for event in self._cancel.values():
                event.set()
            processes = [(self.jobs[job_id], proc) for job_id, proc in self._process.items()]
            self._wake.notify_all()
        end = time.monotonic() + grace
        for job, proc in processes:
            proc.join(max(0.0, end - time.monotonic()))
            if proc.is_alive():
                proc.terminate()
                proc.join(2.0)
            if proc.is_alive():  # pragma: no cover - terminate ignored
                proc.kill()
                proc.join(2.0)
            self._remove_staging(job, proc.pid)
        self._thread.join(grace)

    def _remove_staging(self, job: Job, pid: int | None) -> None:
        """Remove the staging folder a terminated job left beside its output (its result
        folder itself is untouched: the old result, or none)."""
        if job.output is None or pid is None:
            return
        sub, name = job.output
        for stage in self.workspace.folder(sub).glob(f".{name}.staging-{pid}-*"):
            shutil.rmtree(stage, ignore_errors=True)

    # ------------------------------------------------------------------ running

    def _run_queue(self) -> None:
        while True:
            with self._wake:
                while not self._queue and not self._closing:
                    self._wake.wait()
                if self._closing:
                    return
                job = self.jobs[self._queue.pop(0)]
            try:
                self._run(job)
            except Exception as exc:  # the queue must go on
                log.exception("job %s could not run", job.id)
                job.state, job.error, job.ended = "failed", f"could not start: {exc}", time.time()
                self._changed(job, save=True)

    def _run(self, job: Job) -> None:
        from layered3d.workbench.worker import job_main

        log_file = self.log_path(job.id)
        try:  # the log exists from the start, even for a process that dies before writing
            with open(log_file, "a", encoding="utf-8") as fh:
                fh.write(f"workbench job {job.id}: {job.title}\n")
        except OSError as exc:
            log.warning("could not write the log of job %s: %s", job.id, exc)
        events = self._ctx.Queue()
        cancel = self._ctx.Event()
        proc = self._ctx.Process(target=job_main, name=f"layered3d-job-{job.id}",
                                 args=(job.kind, job.payload, events, cancel,
                                       str(self.log_path(job.id))), daemon=True)
        with self._lock:
            if self._closing:
                return
            self._cancel[job.id] = cancel
            self._process[job.id] = proc
            job.state, job.started = "running", time.time()
            proc.start()
        self._changed(job, save=True)
        final: dict | None = None
        ended = False
        while True:
            try:  # (once the process has ended, what it sent is in the pipe: drain it)
                event = events.get(timeout=0.5 if ended else 0.2)
            except queue_mod.Empty:
                if ended:
                    break
                ended = not proc.is_alive()
                continue
            with self._lock:
                job.events.append(event)
            if event.get("t") in ("done", "error"):
                final = event
            self._changed(job)
        proc.join(5.0)
        with self._lock:
            self._cancel.pop(job.id, None)
            self._process.pop(job.id, None)
            job.ended = time.time()
            if final is not None and final["t"] == "done":
                job.state = "cancelled" if cancel.is_set() else "done"
            elif final is not None:
                job.state, job.error = "failed", final.get("message")
                job.error_field = final.get("field")
            elif cancel.is_set() or self._closing:
                job.state, job.error = "cancelled", "stopped before it wrote its result"
            else:
                job.state = "failed"
                job.error = (f"the job's process ended without a result (exit code "
                             f"{proc.exitcode}): see its log")
        self._changed(job, save=True)
