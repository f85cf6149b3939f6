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


def test_a_cold_fused_pass_compiles_the_emitted_light_in_a_child_process(tmp_path, monkeypatch):
    """A first run compiles the views' emitted light on another core while the fused pass
    compiles: the child writes numba's cache, the run then loads it."""
    from optimize.projectors import precompile
    from optimize.projectors.separable import MatrixFreeProjector

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))  # the child's cache: empty
    monkeypatch.setattr(base, "kernels_cached", lambda dispatchers, dtype: False)  # all cold
    monkeypatch.setattr(base, "_WARMED", set())
    proj = MatrixFreeProjector.tiny(np.float32)
    proj._compile_companions("emit")  # nothing needed after the emitted light
    assert not precompile._RUNNING
    proj._compile_companions("fused")
    assert list(precompile._RUNNING) == [("separable", "float32", "emit")]
    assert precompile.wait("separable", np.float32, "emit") is True
    assert precompile.wait("separable", np.float32, "emit") is None  # waited for once
    written = [f.name for f in tmp_path.rglob("*.nbi")]
    assert any("emit_kernel" in name for name in written), written


def test_warm_up_waits_for_a_child_compiling_the_kernel(monkeypatch):
    from optimize.projectors import precompile

    order: list[str] = []

    class Child:
        def wait(self) -> int:
            order.append("waited")
            return 0

    monkeypatch.setattr(base, "_WARMED", set())
    monkeypatch.setitem(precompile._RUNNING, ("probe", "float32", "emit"), Child())
    base.warm_up_once("probe", np.float32, "emit", (), lambda: order.append("loaded"))
    assert order == ["waited", "loaded"]
    assert ("probe", "float32", "emit") not in precompile._RUNNING


def test_the_compile_worker_refuses_what_it_cannot_compile(capsys):
    from optimize.projectors import compile_worker, precompile

    assert compile_worker.main(["exact", "float32", "emit"]) == 2
    assert compile_worker.main(["separable", "float32", "nonsense"]) == 2
    assert "unknown operation 'nonsense'" in capsys.readouterr().err
    assert precompile.start("exact", np.float32, "emit") is False  # only the separable kernels
