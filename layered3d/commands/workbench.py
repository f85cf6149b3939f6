"""``layered3d workbench [--dir WORKSPACE] [--port N] [--no-browser]``: the local web app.

Serves the workbench on 127.0.0.1 only and prints its address once, with a random access token
(a request without it gets 403). Results, uploads, prints and job records go to the workspace
folder. Ctrl-C stops the server and its jobs (a job stopped that way leaves no partial result).
"""

from __future__ import annotations

import argparse
import contextlib
import secrets
import socket
import sys

from layered3d.commands import command_help
from layered3d.console import say
from layered3d.errors import UsageError, UserError
from layered3d.options import finite_float

#: Port used when ``--port`` is not given.
DEFAULT_PORT = 8731


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``workbench`` subcommand."""
    p = sub.add_parser("workbench", help=command_help("workbench"),
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dir", default="layered3d-workspace", metavar="WORKSPACE",
                   help="workspace folder for results, uploads and jobs (default "
                        "./layered3d-workspace; created if missing)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, metavar="N",
                   help=f"port on 127.0.0.1 (default {DEFAULT_PORT}; 0 picks a free one)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser")
    p.add_argument("--upload-limit-mb", type=finite_float, default=512.0, metavar="MB",
                   help="largest upload accepted (default 512 MB)")
    p.set_defaults(func=run)


def bind(port: int) -> socket.socket:
    """A listening socket on 127.0.0.1:``port`` (0: a free port).

    Raises
    ------
    UsageError
        ``port`` out of range. :class:`UserError`: the port is taken.
    """
    if not 0 <= port <= 65535:
        raise UsageError(f"--port must be in 0..65535, got {port}")
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind(("127.0.0.1", port))
    except OSError as exc:
        sock.close()
        raise UserError(f"--port {port}: cannot listen on 127.0.0.1:{port} ({exc.strerror}); "
                        "choose another, or --port 0 for a free one") from None
    sock.listen(64)
    sock.set_inheritable(True)
    return sock


def run(args: argparse.Namespace) -> int:
    """Run ``workbench``."""
    import uvicorn

    from layered3d.workbench.jobs import JobManager
    from layered3d.workbench.server import Bench, create_app
    from layered3d.workbench.workspace import Workspace

    workspace = Workspace.open(args.dir, args.upload_limit_mb)
    sock = bind(args.port)
    token = secrets.token_urlsafe(24)
    bench = Bench(workspace, JobManager(workspace), token)
    app = create_app(bench)
    port = sock.getsockname()[1]
    url = f"http://127.0.0.1:{port}/?token={token}"
    config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                            timeout_graceful_shutdown=3)
    server = uvicorn.Server(config)
    say(f"workspace {workspace.root}")
    print(f"layered3d workbench: {url}", flush=True)
    say("Ctrl-C stops it (and its jobs)")
    if not args.no_browser:
        import webbrowser

        with contextlib.suppress(Exception):  # no browser: the URL is printed
            webbrowser.open(url)
    try:
        server.run(sockets=[sock])
    except KeyboardInterrupt:  # uvicorn re-raises the Ctrl-C it handled: the way to stop
        pass
    finally:
        bench.close()
        sock.close()
        sys.stdout.flush()
    say("workbench stopped")
    return 0
