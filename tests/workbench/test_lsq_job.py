"""An ``lsq`` job in the workbench: heartbeats within the one-channel step reach the job's
events and the page (not its chart), and a cancel stops the channel part-way (issue 16)."""

from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest

pytestmark = pytest.mark.slow

#: The README's lsq example (3×3 views of a grey scene, 3 layers); at 24² px it solves in
#: about 17 s, at 12² px in about 2.5 s (2-core AMD EPYC).
LSQ = {"input": "sample:oblique-grey", "grid": ["3", "3"], "solver": "lsq"}


def _submit(workbench, name: str, resolution: str) -> str:
    r = httpx.post(f"{workbench.url}/api/jobs/optimize",
                   headers={"X-Workbench-Token": workbench.token}, timeout=60,
                   json={"options": {**LSQ, "resolution": [resolution, resolution]},
                         "name": name})
    assert r.status_code == 200, r.text
    return r.json()["id"]


def _wait_for(workbench, job_id: str, kind: str, timeout: float = 300) -> None:
    jobs = workbench.bench.jobs
    end = time.monotonic() + timeout
    while not any(e.get("t") == kind for e in jobs.get(job_id).events):
        assert jobs.get(job_id).state in ("queued", "running"), jobs.get(job_id).error
        assert time.monotonic() < end, f"no {kind} event"
        time.sleep(0.05)


def test_heartbeats_reach_the_events_between_the_steps(workbench):
    job_id = _submit(workbench, "lsq-done", "12")
    job = workbench.bench.jobs.wait(job_id, 300)
    assert job.state == "done", job.error
    solve = [e for e in job.events if e["t"] in ("step", "progress")]
    steps = [e for e in solve if e["t"] == "step"]
    assert [(e["i"], e["n"]) for e in steps] == [(0, 1), (1, 1)]  # one per completed step
    beats = solve[1:-1]
    assert solve[0] is steps[0] and solve[-1] is steps[1] and len(beats) >= 2
    assert all(b["t"] == "progress" and b["i"] == 1 and b["n"] == 1 for b in beats)
    apps = [b["counts"]["operator applications"] for b in beats]
    assert apps == sorted(apps) and len(set(apps)) == len(apps)
    assert min(np.diff([b["s"] for b in beats])) >= 0.5 - 2e-3  # two a second at most
    assert "trust-region steps" in beats[-1]["text"] and beats[-1]["total"] == 50
    assert job.summary()["last_progress"] is None  # the step ended: the list shows the step
    history = (workbench.workspace / "results" / "lsq-done" / "history.csv").read_text()
    assert len(history.splitlines()) == 3


def test_the_page_shows_an_lsq_channel_under_way_and_cancel_stops_it(page, workbench):
    job_id = _submit(workbench, "lsq-cancel", "24")
    page.click("button[data-tab=optimise]")
    row = f"#job-list tr[data-job='{job_id}']"
    page.wait_for_selector(row, timeout=30_000)
    page.click(f"{row} button:text('Watch')")
    _wait_for(workbench, job_id, "progress")
    page.wait_for_function("/iteration 1\\/1 under way: channel 1\\/1.*operator applications/"
                           ".test(document.querySelector('#job-progress').textContent)",
                           timeout=30_000)
    assert workbench.bench.jobs.get(job_id).summary()["last_progress"]["i"] == 1
    page.wait_for_function(f"document.querySelector(\"{row}\").textContent.includes('under way')",
                           timeout=10_000)  # the job list refreshes every 2 s
    assert page.evaluate("window.layered3dWorkbench.chartPoints()") == 1  # heartbeats: no points
    started = time.monotonic()
    page.click(f"{row} button.cancel")
    job = workbench.bench.jobs.wait(job_id, 120)
    stopped = time.monotonic() - started
    assert job.state == "cancelled"
    # the channel needs ~17 s; cancelled, it stops at once (then the outputs are written)
    assert stopped < 10, stopped
    done = next(e for e in job.events if e["t"] == "done")
    assert done["stopped_by"] == "cancelled" and done["iterations"] == 0
    metrics = json.loads((workbench.workspace / "results" / "lsq-cancel" /
                          "metrics.json").read_text())
    assert metrics["stopped_by"] == "cancelled" and metrics["iterations"] == 0
    assert [e["i"] for e in job.events if e["t"] == "step"] == [0]
    page.wait_for_function("/cancelled/.test(document.querySelector('#job-progress').textContent)",
                           timeout=30_000)
    assert job.summary()["last_progress"] is None  # ended: nothing is under way any more
    page.wait_for_function(f"!document.querySelector(\"{row}\").textContent.includes('under "
                           "way')", timeout=10_000)
    assert "stops at its next check" in page.inner_text("#job-events")
