"""Fixtures of the workbench tests: a real server on a free port, a real headless Chromium.

The server runs in a thread of the test process (uvicorn on 127.0.0.1, port 0), with a fresh
workspace per module; jobs run in their own processes as in use. The browser is the system's
Chromium driven by Playwright. Under CI (``.ci/run`` sets ``LAYERED3D_REQUIRE_BROWSER``; ``CI``
counts too) a missing browser or Playwright fails the tests; elsewhere it skips them. Every
page test saves a screenshot under ``tests/workbench/screenshots/`` (git-ignored).
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

SCREENSHOTS = Path(__file__).parent / "screenshots"


@dataclass
class Running:
    """A workbench server of a test: its base URL, token, bench and workspace."""

    url: str
    token: str
    bench: object
    workspace: Path

    def address(self, path: str = "/") -> str:
        """``path`` on the server, with the token."""
        sep = "&" if "?" in path else "?"
        return f"{self.url}{path}{sep}token={self.token}"


def start_server(workspace: Path, upload_limit_mb: float = 64) -> tuple[Running, object, threading.Thread]:
    """Start a workbench on a free port; returns ``(running, uvicorn server, thread)``."""
    import uvicorn

    from layered3d.commands.workbench import bind
    from layered3d.workbench.jobs import JobManager
    from layered3d.workbench.server import Bench, create_app
    from layered3d.workbench.workspace import Workspace

    ws = Workspace.open(workspace, upload_limit_mb)
    bench = Bench(ws, JobManager(ws), "test-token-" + os.urandom(6).hex())
    sock = bind(0)
    server = uvicorn.Server(uvicorn.Config(create_app(bench), log_level="warning",
                                           access_log=False, lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    end = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > end:
            raise RuntimeError("the workbench server did not start")
        time.sleep(0.02)
    port = sock.getsockname()[1]
    return Running(f"http://127.0.0.1:{port}", bench.token, bench, ws.root), server, thread


@pytest.fixture(scope="module")
def workbench(tmp_path_factory) -> Iterator[Running]:
    """A running workbench with a fresh workspace (one per test module)."""
    running, server, thread = start_server(tmp_path_factory.mktemp("workspace"))
    try:
        yield running
    finally:
        server.should_exit = True  # type: ignore[attr-defined]
        thread.join(10)
        running.bench.close()  # type: ignore[attr-defined]


def _required() -> bool:
    return bool(os.environ.get("LAYERED3D_REQUIRE_BROWSER") or os.environ.get("CI"))


def _chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="session")
def browser():
    """Headless Chromium (the system's) through Playwright."""
    exe = _chromium()
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        if _required():
            pytest.fail("playwright is not installed (pip install -e '.[test]')")
        pytest.skip("playwright is not installed")
    if exe is None:
        if _required():
            pytest.fail("chromium is not installed (apt-get install chromium)")
        pytest.skip("chromium is not installed")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=exe,
                              args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                                    "--ignore-gpu-blocklist", "--disable-dev-shm-usage"])
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser, workbench, request):
    """A page of the workbench, opened with its token; saves a screenshot at the end."""
    context = browser.new_context(viewport={"width": 1500, "height": 1000}, accept_downloads=True)
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.goto(workbench.address("/"))
    pg.wait_for_selector("#tabs")
    try:
        yield pg
    finally:
        SCREENSHOTS.mkdir(exist_ok=True)
        try:
            pg.screenshot(path=str(SCREENSHOTS / f"{request.node.name}.png"), full_page=True)
        finally:
            context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"
