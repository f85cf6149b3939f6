"""The workbench in a real browser: scene, plan, a live solve, cancel, the job queue, results.

Each test drives headless Chromium against a running server (conftest.py) and saves a
screenshot of its page.
"""

from __future__ import annotations

import json
import os
import signal
import time

import httpx
import pytest

pytestmark = pytest.mark.slow

#: A small job: 3×3 views of 48² px, 3 layers (its output stage takes a second, not seven).
SMALL = {"input": "sample:perspective-grey", "grid": "3 3", "layers": "3", "resolution": "48 48"}
#: The same options as the page sends them (list fields split).
SMALL_API = {**SMALL, "grid": ["3", "3"], "resolution": ["48", "48"]}


def _fill(page, options: dict) -> None:
    """Type ``options`` into their fields, on whichever tab each is."""
    for key, value in options.items():
        tab = page.eval_on_selector(f"[data-opt={key}]", "f => f.closest('.tab').id.slice(4)")
        page.click(f"button[data-tab={tab}]")
        page.fill(f"[data-opt={key}]", value)


def _load_sample(page, name: str = "sample:perspective-grey") -> None:
    page.wait_for_selector("#sample-select option", state="attached")
    page.select_option("#sample-select", name)
    page.click("#use-sample")
    page.wait_for_selector("#scene-facts dt", timeout=120_000)


def test_scene_shows_info_views_and_parallax(page):
    _load_sample(page, "sample:perspective-rgb")
    text = page.inner_text("#scene-facts")
    assert "7 × 7" in text and "128 × 128 px" in text and "built-in scene" in text
    assert page.locator("#view-grid img").count() == 49
    page.wait_for_function("[...document.querySelectorAll('#view-grid img')].slice(0, 7)"
                           ".every(i => i.complete && i.naturalWidth > 0)")
    first = page.get_attribute("#parallax-view", "src")
    page.click("#parallax-play")
    page.wait_for_function(f"document.querySelector('#parallax-view').src.indexOf({first!r}) < 0")
    page.click("#parallax-play")
    # the geometry of a built-in scene is fixed: shown, not editable
    assert page.input_value("[data-opt=baseline]") == "50 50"
    assert page.input_value("[data-opt=camera-distance]") == "300"
    assert page.is_disabled("[data-opt=baseline]")


def test_a_wrong_path_is_an_inline_message(page):
    page.fill("#input-path", "/no/such/light/field")
    page.click("#load-scene")
    page.wait_for_selector("label.field-error .field-message")
    message = page.inner_text("label.field-error .field-message")
    assert "no such file" in message and "Traceback" not in page.content()


def test_the_plan_follows_the_fields(page):
    _load_sample(page)
    page.click("button[data-tab=display]")
    page.wait_for_selector("#plan-decisions tr td", timeout=120_000)
    assert "5 layers" in page.inner_text("#plan-summary")
    page.fill("[data-opt=layers]", "3")
    page.wait_for_function("document.querySelector('#plan-summary').innerText.includes('3 layers')",
                           timeout=120_000)
    before = page.inner_text("#plan-summary")
    page.fill("[data-opt=resolution]", "40 40")
    page.wait_for_function("document.querySelector('#plan-summary').innerText.includes('40 × 40 px')",
                           timeout=120_000)
    assert page.inner_text("#plan-summary") != before
    page.wait_for_function("document.querySelector('#plan-dof').naturalWidth > 0")
    page.fill("[data-opt=layers]", "0")  # an impossible number: a message at the field
    page.wait_for_selector("#tab-display label.field-error .field-message", timeout=60_000)
    assert "layers" in page.inner_text("#tab-display label.field-error")


def _job_state(workbench, job_id: str) -> dict:
    r = httpx.get(f"{workbench.url}/api/jobs/{job_id}",
                  headers={"X-Workbench-Token": workbench.token}, timeout=30)
    return r.json()


def test_a_solve_streams_its_chart_and_writes_a_result(page, workbench):
    _load_sample(page)
    _fill(page, {k: v for k, v in SMALL.items() if k != "input"})
    page.click("button[data-tab=optimise]")
    page.fill("[data-opt=iterations]", "60")
    page.fill("#result-name", "live")
    page.click("#run-job")
    page.wait_for_function("/done|failed|cancelled/.test(document.querySelector('#job-progress').textContent)",
                           timeout=240_000)
    final = page.evaluate("window.layered3dWorkbench.chartPoints()")
    assert "done" in page.inner_text("#job-progress")
    assert final == 61  # every iterate (the cancel test sees the chart grow while a job runs)
    folder = workbench.workspace / "results" / "live"
    for name in ("layers.npz", "history.csv", "metrics.json", "result.json", "report.html",
                 "layer_00.png", "manifest.json"):
        assert (folder / name).is_file(), name
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["iterations"] == 60
    # the same files the command writes: `layered3d rerun` repeats the job from result.json
    record = json.loads((folder / "result.json").read_text())
    assert record["job"]["command"] == "optimize"
    page.click("button[data-tab=result]")
    page.click("#result-list a:text('live')")
    page.wait_for_selector("#result-layers img")
    assert page.locator("#result-layers img").count() == 3
    assert "dB" in page.inner_text("#result-facts")
    assert page.locator("#result-psnr-map div").count() == 9


def test_cancel_stops_within_an_iteration_and_keeps_the_layers(page, workbench):
    _load_sample(page)
    _fill(page, {k: v for k, v in SMALL.items() if k != "input"})
    page.click("button[data-tab=optimise]")
    page.fill("[data-opt=iterations]", "100000")
    page.fill("#result-name", "cancelled")
    page.click("#run-job")
    page.wait_for_function("window.layered3dWorkbench.chartPoints() >= 5", timeout=240_000)
    seen = page.evaluate("window.layered3dWorkbench.chartPoints()")
    job_id = page.evaluate("window.layered3dWorkbench.watched()")
    # the chart grows while the job runs
    page.wait_for_function(f"window.layered3dWorkbench.chartPoints() > {seen}", timeout=120_000)
    # a second job queues behind the first; cancelled while queued, it never runs
    page.fill("#result-name", "never")
    page.click("#run-job")
    second = f"#job-list tr[data-state=queued]:not([data-job='{job_id}'])"
    page.wait_for_selector(second, timeout=30_000)
    queued = page.get_attribute(second, "data-job")
    page.click(f"#job-list tr[data-job='{queued}'] button.cancel")
    page.wait_for_selector(f"#job-list tr[data-job='{queued}'][data-state=cancelled]", timeout=30_000)
    at_cancel = _job_state(workbench, job_id)["last_step"]["i"]
    page.click(f"#job-list tr[data-job='{job_id}'] button.cancel")
    end = time.monotonic() + 120
    while _job_state(workbench, job_id)["state"] not in ("cancelled", "failed", "done"):
        assert time.monotonic() < end, "the cancelled job did not stop"
        time.sleep(0.2)
    job = _job_state(workbench, job_id)
    assert job["state"] == "cancelled"
    folder = workbench.workspace / "results" / "cancelled"
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["stopped_by"] == "cancelled"
    done = next(e for e in job["events"] if e["t"] == "done")
    # the solver stopped at the first iterate after the request reached it: within an iteration
    assert at_cancel <= done["cancel_seen_at"] <= metrics["iterations"] <= done["cancel_seen_at"] + 1
    assert (folder / "layers.npz").is_file()
    assert not (workbench.workspace / "results" / "never").exists()


def test_the_server_survives_a_crashed_job_and_a_client_that_leaves(workbench):
    headers = {"X-Workbench-Token": workbench.token}
    with httpx.Client(base_url=workbench.url, headers=headers, timeout=60) as client:
        r = client.post("/api/jobs/optimize", json={"options": {**SMALL_API, "iterations": "100000"},
                                                    "name": "crash"})
        job_id = r.json()["id"]
        # a client reads the first events of the stream and disconnects
        with client.stream("GET", f"/api/jobs/{job_id}/events") as stream:
            for line in stream.iter_lines():
                if '"t": "step"' in line:
                    break
        jobs = workbench.bench.jobs
        end = time.monotonic() + 60
        while job_id not in jobs._process:
            assert time.monotonic() < end
            time.sleep(0.1)
        os.kill(jobs._process[job_id].pid, signal.SIGKILL)  # the job's process dies
        job = jobs.wait(job_id, 60)
        assert job.state == "failed" and "ended without a result" in job.error
        assert not (workbench.workspace / "results" / "crash").exists()  # nothing partial
        # the server goes on serving, and runs the next job
        assert client.get("/api/jobs").status_code == 200
        r = client.post("/api/jobs/optimize", json={"options": {**SMALL_API, "iterations": "2"},
                                                    "name": "after-crash"})
        assert jobs.wait(r.json()["id"], 240).state == "done"


def test_results_are_listed_and_compared(page, workbench):
    headers = {"X-Workbench-Token": workbench.token}
    names = []
    for solver in ("sart", "fista"):
        r = httpx.post(f"{workbench.url}/api/jobs/optimize", headers=headers, timeout=60, json={
            "options": {**SMALL_API, "iterations": "8", "solver": solver},
            "name": f"compare-{solver}"})
        assert r.status_code == 200, r.text
        assert workbench.bench.jobs.wait(r.json()["id"], 300).state == "done"
        names.append(f"compare-{solver}")
    page.click("button[data-tab=result]")
    for name in names:
        page.wait_for_selector(f"#result-list tr[data-result='{name}']")
        page.check(f"#result-list tr[data-result='{name}'] input.compare")
    page.click("#compare-results")
    page.wait_for_selector("#compare-chart .u-legend")
    legend = page.inner_text("#compare-chart .u-legend")
    assert all(name in legend for name in names)
    # two curves drawn: uPlot keeps one path per series
    assert page.locator("#compare-chart .u-series").count() >= 3  # x + two results


def test_a_folder_upload_becomes_the_input(page, tmp_path):
    from optimize.examples import write_example

    made = write_example("folder", tmp_path / "views")
    files = sorted(str(p) for p in made.input.iterdir() if p.is_file())
    page.fill("[data-opt=grid]", "9 9")  # plain numbered views: the grid is the user's to say
    page.set_input_files("#upload-files", files)
    page.wait_for_function("document.querySelector('#upload-status').textContent.includes('uploaded')",
                           timeout=120_000)
    page.wait_for_selector("#scene-facts dt", timeout=120_000)
    assert "uploads" in page.input_value("#input-path")
    facts = page.inner_text("#scene-facts")
    assert "folder" in facts and "9 × 9" in facts
    assert page.locator("#view-grid img").count() == 81


def test_geometry_is_prefilled_and_an_edit_overrides_it(page, workbench):
    made = httpx.post(f"{workbench.url}/api/examples/hci", timeout=300,
                      headers={"X-Workbench-Token": workbench.token}).json()
    page.fill("#input-path", made["path"])
    page.click("#load-scene")
    page.wait_for_selector("#scene-facts dt", timeout=120_000)
    assert "parameters.cfg" in page.inner_text("#scene-facts")
    baseline = page.input_value("[data-opt=baseline]")
    assert baseline and not page.is_disabled("[data-opt=baseline]")  # prefilled, editable
    # left as the scene gave it, the value is not sent: the geometry keeps its source
    assert "baseline" not in page.evaluate("import('/static/js/common.js').then(m => m.collectOptions())")
    page.fill("[data-opt=baseline]", "20 20")
    page.click("#load-scene")
    page.wait_for_function("document.querySelector('#scene-facts').innerText.includes('baseline 20 × 20 mm')",
                           timeout=120_000)
    assert "options" in page.inner_text("#scene-facts")


def test_a_long_solve_keeps_a_chart_of_bounded_size(page):
    """100,000 iterates (a long solve of a small problem): the chart keeps every iterate up to
    2,000, then every second, fourth … one plus the latest, evenly spread over the solve."""
    page.click("button[data-tab=optimise]")
    state = page.evaluate("""() => {
        const w = window.layered3dWorkbench;
        const sizes = [];
        for (let i = 0; i <= 100000; i++) {
          w.chartFeed({t: "step", i, s: i * 1e-3, psnr: 20 + i * 1e-5});
          if (i === 1999 || i === 2000 || i === 2001 || i === 99999) sizes.push(w.chartPoints());
        }
        return {sizes, stride: w.chartStride(), points: w.chartPoints(), seen: w.chartData()};
    }""")
    assert state["sizes"][:3] == [2000, 1001, 1002]  # full at 2,001: every second one kept (+ latest)
    assert state["stride"] == 64 and state["points"] <= 2001  # 100,000 / 64 ≈ 1,563
    iterations, seconds, psnr = state["seen"]
    assert iterations[0] == 0 and iterations[-1] == 100000  # the first and the latest
    assert all(i % 64 == 0 for i in iterations[:-1])
    assert seconds == sorted(seconds) and psnr[-1] == pytest.approx(21.0)
    page.wait_for_timeout(300)  # the throttled redraw drew it
    assert page.locator("#psnr-chart canvas").count() >= 1
