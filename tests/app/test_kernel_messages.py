"""First use compiles the numba kernels: the CLI says so, with the time it took."""

from __future__ import annotations

import time

import numpy as np

from layered3d import console
from optimize.jit_events import KERNEL_LISTENERS, KernelSetUp
from optimize.projectors import base


def test_warm_up_tells_the_listeners_before_and_after(monkeypatch):
    heard: list[KernelSetUp] = []
    ran: list[int] = []
    monkeypatch.setattr(base, "kernels_cached", lambda dispatchers, dtype: False)
    KERNEL_LISTENERS.append(heard.append)
    try:
        base.warm_up_once("probe", np.float32, "forward", (), lambda: ran.append(1))
        base.warm_up_once("probe", np.float32, "forward", (), lambda: ran.append(1))  # once
        base.warm_up_once("probe", np.float32, "fused", (), lambda: ran.append(2))
    finally:
        KERNEL_LISTENERS.remove(heard.append)
    assert ran == [1, 2]
    assert [(e.kind, e.dtype, e.operation, e.cached, e.seconds is None) for e in heard] == [
        ("probe", "float32", "forward projection", False, True),
        ("probe", "float32", "forward projection", False, False),
        ("probe", "float32", "fused pass", False, True),
        ("probe", "float32", "fused pass", False, False)]


def test_the_cli_says_compiling_first_run_only(capsys, monkeypatch):
    monkeypatch.setattr(console, "COMPILE_NOTICE_S", 0.05)
    with console.configured(console.NORMAL):
        (listener,) = [f for f in KERNEL_LISTENERS if f is console._kernel_set_up]
        listener(KernelSetUp("exact", "float64", False, operation="fused pass"))  # cold: at once
        time.sleep(0.02)
        listener(KernelSetUp("exact", "float64", False, 97.4, operation="fused pass"))
        listener(KernelSetUp("separable", "float32", True, operation="forward projection"))
        listener(KernelSetUp("separable", "float32", True, 0.01, operation="forward projection"))
        listener(KernelSetUp("rowwise", "float32", True, operation="fused pass"))  # looked warm
        time.sleep(0.2)
        listener(KernelSetUp("rowwise", "float32", True, 12.0, operation="fused pass"))
    err = capsys.readouterr().err.splitlines()
    assert err == ["  compiling the exact fused pass (float64): first run only, cached for later "
                   "runs …", "  compiled the exact fused pass (float64) in 97 s",
                   "  compiling the rowwise fused pass (float32): first run only, cached for "
                   "later runs …", "  compiled the rowwise fused pass (float32) in 12 s"]
    assert console._kernel_set_up not in KERNEL_LISTENERS  # removed when the CLI is done


def test_the_cache_check_reads_numbas_index(tmp_path, monkeypatch):
    from optimize.projectors.kernels import separable

    kernel = separable.forward_kernel
    assert base.kernels_cached((kernel,), np.float32) in (True, False)
    assert base.kernels_cached((), np.float32) is True  # nothing to compile
    files = kernel._cache._cache_file
    monkeypatch.setattr(files, "_index_path", str(tmp_path / "absent.nbi"))
    assert base.kernels_cached((kernel,), np.float32) is False  # no index: a compile


def test_a_sart_solve_compiles_only_its_fused_pass():
    """In a fresh process, a SART solve on the matrix-free projector sets up (compiles, or
    loads from numba's cache) the fused pass alone: no forward or back projection kernel."""
    import subprocess
    import sys

    code = (
        "from optimize.jit_events import KERNEL_LISTENERS\n"
        "heard = []\n"
        "KERNEL_LISTENERS.append(lambda e: heard.append((e.kind, e.operation)) "
        "if e.seconds is None else None)\n"
        "from optimize.scenes import sample_scene\n"
        "from optimize.problem import prepare_problem\n"
        "from optimize.solvers.registry import get_solver\n"
        "import numpy as np\n"
    )
    probe = subprocess.run([sys.executable, "-c", code + SART_PROBE], capture_output=True,
                           text=True, timeout=600)
    assert probe.returncode == 0, probe.stderr
    assert probe.stdout.strip().splitlines()[-1] == "[('separable', 'fused pass')]"


SART_PROBE = """
scene = sample_scene("perspective-grey", (3, 3), (16, 16))
from optimize.projectors import make_projector
lf = scene.light_field
proj = make_projector(lf.geometry, scene.display, lf.data.shape[:2], lf.data.shape[2:4])
solver = get_solver("sart").factory(prepare_problem(proj, lf.data))
from optimize.solvers.base import StopRules
solver.run(StopRules(iterations=3))
print(heard)
"""
