"""Optimise and result tabs: solve jobs, their live events, the result folders.

Routes
------
``POST /api/jobs/optimize`` ``{"options": {...}, "name": optional}``
    Queue an optimize job writing ``results/NAME`` (the same folder ``layered3d optimize
    --out`` writes). The options are checked first: a bad field is a 400 naming it.
``GET /api/jobs`` / ``GET /api/jobs/{id}``
    The jobs (newest first) / one job with its events.
``GET /api/jobs/{id}/events?from=N``
    Server-sent events: every event of the job from the ``N``-th, then the new ones as they
    come, then ``end`` with the job's final record.
``POST /api/jobs/{id}/cancel``, ``GET /api/jobs/{id}/log``
``GET /api/results``, ``GET /api/results/{name}``, ``GET /api/results/{name}/history``
    The result folders of the workspace, one result's record and metrics, its PSNR history.
``GET /api/results/{name}/file/{path}``
    A file of a result (``layer_00.png``, ``views/view_00_00.png``, ``report.html``, ...).
"""

from __future__ import annotations

import asyncio
import csv
import json
from pathlib import Path
from typing import Any

from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, PlainTextResponse, StreamingResponse
from starlette.routing import BaseRoute, Route

from layered3d.workbench.api_scene import job_spec, options_of
from layered3d.workbench.errors import BadRequest
from layered3d.workbench.workspace import safe_name

#: How often the event stream looks for new events (seconds).
POLL = 0.1


def read_history(folder: Path) -> list[dict[str, float]]:
    """``history.csv`` of a result folder as ``[{"i", "s", "psnr", "rmse"}, ...]``."""
    path = folder / "history.csv"
    if not path.is_file():
        return []
    rows = []
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            try:
                rows.append({"i": int(row["iteration"]), "s": float(row["seconds"]),
                             "psnr": float(row["psnr_db"]), "rmse": float(row["rmse"])})
            except (KeyError, ValueError):
                continue
    return rows


def result_summary(folder: Path) -> dict[str, Any] | None:
    """What the result list shows of ``folder``; ``None`` if it holds no result."""
    try:
        record = json.loads((folder / "result.json").read_text(encoding="utf-8"))
        metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    keep = ("psnr_as_printed_db", "psnr_model_db", "psnr_as_printed_srgb_db", "iterations",
            "seconds", "total_seconds", "stopped_by", "layers", "resolution", "views",
            "light_field_resolution", "channels", "solver_model", "ray_model", "as_printed",
            "per_view_psnr_as_printed_db")
    return {"name": folder.name, "scene": record.get("scene"), "input": record.get("input"),
            "created": record.get("created"), "solver": (record.get("solver") or {}).get("name"),
            "display": record.get("display"), "printer": record.get("printer"),
            "metrics": {k: metrics[k] for k in keep if k in metrics},
            "files": sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                            if p.is_file())}


def routes(bench) -> list[BaseRoute]:
    """The job and result routes of ``bench``."""
    ws, jobs = bench.workspace, bench.jobs

    async def submit(request: Request) -> JSONResponse:
        body = await request.json()
        options = options_of(body)
        spec = job_spec("optimize", {**options, "out": "(checked)"})  # a bad field: 400 now
        stem = body.get("name") or _stem(options)
        name = safe_name(stem, "name") if body.get("name") else ws.unique("results", stem)
        out = ws.child("results", name)
        solve = spec.solve
        job = jobs.submit("optimize", f"optimize {options['input']} → {name}",
                          {"options": options, "out": str(out)}, output=("results", name),
                          plan={"iterations": solve.iterations, "time_budget": solve.time_budget_s,
                                "target_psnr": solve.target_psnr_db, "solver": solve.solver})
        return JSONResponse(job.summary())

    def listing(request: Request) -> JSONResponse:
        return JSONResponse({"jobs": [j.summary() for j in jobs.list()]})

    def _job(request: Request):
        job = jobs.get(request.path_params["id"])
        if job is None:
            raise BadRequest(f"no job {request.path_params['id']!r}", None, 404)
        return job

    def detail(request: Request) -> JSONResponse:
        job = _job(request)
        return JSONResponse({**job.summary(), "events": list(job.events)})

    def cancel(request: Request) -> JSONResponse:
        job = _job(request)
        return JSONResponse({"cancelled": jobs.cancel(job.id), **job.summary()})

    def job_log(request: Request) -> PlainTextResponse:
        job = _job(request)
        path = jobs.log_path(job.id)
        text = path.read_text(encoding="utf-8", errors="replace") if path.is_file() else ""
        return PlainTextResponse(text[-200_000:])

    async def events(request: Request) -> StreamingResponse:
        job = _job(request)
        try:
            start = max(0, int(request.query_params.get("from", "0")))
        except ValueError:
            raise BadRequest("from must be a whole number", "from") from None

        async def stream():
            n = start
            yield f"event: job\ndata: {json.dumps(job.summary())}\n\n"
            while True:
                batch = job.events[n:]
                if batch:  # one write per poll, however many events a fast solve sent
                    yield "".join(f"id: {n + k}\ndata: {json.dumps(event)}\n\n"
                                  for k, event in enumerate(batch))
                    n += len(batch)
                if job.state in ("done", "failed", "cancelled") and n >= len(job.events):
                    yield f"event: end\ndata: {json.dumps(job.summary())}\n\n"
                    return
                if await request.is_disconnected():
                    return  # the client left; the job goes on
                await asyncio.sleep(POLL)

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    def results(request: Request) -> JSONResponse:
        items = []
        for folder in ws.folder("results").iterdir():
            if folder.is_dir() and not folder.name.startswith("."):
                summary = result_summary(folder)
                if summary is not None:
                    summary.pop("files")
                    items.append(summary)
        items.sort(key=lambda r: r.get("created") or "", reverse=True)
        return JSONResponse({"results": items})

    def _result_folder(request: Request) -> Path:
        folder = ws.child("results", request.path_params["name"], what="result")
        if not (folder / "result.json").is_file():
            raise BadRequest(f"no result {request.path_params['name']!r} in the workspace",
                             "result", 404)
        return folder

    def result(request: Request) -> JSONResponse:
        folder = _result_folder(request)
        summary = result_summary(folder)
        if summary is None:
            raise BadRequest(f"result {folder.name}: result.json or metrics.json unreadable",
                             "result")
        return JSONResponse(summary)

    def history(request: Request) -> JSONResponse:
        return JSONResponse({"history": read_history(_result_folder(request))})

    def result_file(request: Request) -> FileResponse:
        folder = _result_folder(request)
        path = ws.child("results", folder.name, request.path_params["path"], "file")
        if not path.is_file():
            raise BadRequest(f"result {folder.name} has no file {request.path_params['path']}",
                             "file", 404)
        download = request.query_params.get("download") is not None
        return FileResponse(path, filename=path.name if download else None,
                            headers={"Cache-Control": "no-store"})

    return [
        Route("/api/jobs/optimize", submit, methods=["POST"]),
        Route("/api/jobs", listing),
        Route("/api/jobs/{id}", detail),
        Route("/api/jobs/{id}/cancel", cancel, methods=["POST"]),
        Route("/api/jobs/{id}/log", job_log),
        Route("/api/jobs/{id}/events", events),
        Route("/api/results", results),
        Route("/api/results/{name}", result),
        Route("/api/results/{name}/history", history),
        Route("/api/results/{name}/file/{path:path}", result_file),
    ]


def _stem(options: dict[str, Any]) -> str:
    source = str(options.get("input", "result"))
    stem = source.split(":", 1)[1] if source.startswith("sample:") else Path(source).stem
    return f"{stem}-{options.get('solver', 'sart')}"


__all__ = ["read_history", "result_summary", "routes"]
