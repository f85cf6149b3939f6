"""Thread counts from the work and the free cores (optimize.threads): the rules, and that the
count never changes a result."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from optimize import threads
from optimize.problem import prepare_problem
from optimize.projectors import make_projector
from optimize.scenes import sample_scene


@pytest.fixture(autouse=True)
def _fresh_estimate(monkeypatch):
    monkeypatch.setattr(threads, "_free", None)
    monkeypatch.setattr(threads, "_usage", None)
    monkeypatch.delenv("LAYERED3D_THREADS", raising=False)


def test_free_cores_subtracts_the_other_processes_load(monkeypatch):
    monkeypatch.setattr(threads, "usable_cores", lambda: 4)
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (2.2, 0.0, 0.0))
    assert threads.free_cores(now=100.0) == 2  # 4 cores, 2.2 busy elsewhere
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (9.0, 0.0, 0.0))
    assert threads.free_cores(now=100.5) == 2  # reused within the TTL
    assert threads.free_cores(now=102.0) == 1  # never below one
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (0.1, 0.0, 0.0))
    assert threads.free_cores(now=104.0) == 4


def test_a_core_counts_as_taken_at_three_quarters(monkeypatch):
    """A 2-core machine whose 1-minute load is 0.6 (the tail of a job that ended, a browser)
    keeps both threads; at 0.8 others really hold a core."""
    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (0.6, 0.0, 0.0))
    assert threads.free_cores(now=200.0) == 2
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (0.8, 0.0, 0.0))
    assert threads.free_cores(now=202.0) == 1


def test_the_first_look_knows_the_process_own_use(monkeypatch):
    """The process's CPU time since import counts as its own share of the load, not as
    another process's: a process that was busy loading is not told that a core is taken."""
    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    monkeypatch.setattr(threads.os, "getloadavg", lambda: (1.0, 0.0, 0.0))
    monkeypatch.setattr(threads, "_usage", (100.0, 0.0))
    monkeypatch.setattr(threads.time, "process_time", lambda: 9.0)  # 9 s of CPU in 10 s
    assert threads.free_cores(now=110.0) == 2


def test_small_work_runs_on_one_thread_and_large_work_on_the_free_cores(monkeypatch):
    monkeypatch.setattr(threads, "free_cores", lambda: 8)
    mine = numba.get_num_threads()
    assert threads.kernel_threads(10) == 1
    assert threads.kernel_threads(threads.MIN_WORK_PER_THREAD * 64) == mine
    monkeypatch.setattr(threads, "free_cores", lambda: 1)
    assert threads.kernel_threads(threads.MIN_WORK_PER_THREAD * 64) == 1  # busy machine


def test_the_environment_fixes_the_count(monkeypatch):
    monkeypatch.setattr(threads, "free_cores", lambda: 1)
    monkeypatch.setenv("LAYERED3D_THREADS", "all")
    assert threads.kernel_threads(10) == numba.get_num_threads()
    monkeypatch.setenv("LAYERED3D_THREADS", "1")
    assert threads.kernel_threads(10**9) == 1


def test_threads_for_restores_the_callers_count(monkeypatch):
    monkeypatch.setattr(threads, "kernel_threads", lambda work: 1)
    before = numba.get_num_threads()
    with threads.threads_for(10) as count:
        assert count == 1 and numba.get_num_threads() == 1
    assert numba.get_num_threads() == before


def test_wait_policy_is_passive_unless_the_environment_chose(monkeypatch):
    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.delenv("GOMP_SPINCOUNT", raising=False)
    threads.configure_wait_policy()
    assert threads.os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    threads.configure_wait_policy()
    assert threads.os.environ["OMP_WAIT_POLICY"] == "ACTIVE"


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_the_thread_count_never_changes_a_pass(monkeypatch):
    scene = sample_scene("perspective-rgb", (3, 3), (24, 24))
    lf = scene.light_field
    proj = make_projector(lf.geometry, scene.display, lf.data.shape[:2], lf.data.shape[2:4])
    problem = prepare_problem(proj, lf.data)
    alpha = np.random.default_rng(3).uniform(0, 1, problem.layer_array_shape).astype(np.float32)
    out = {}
    for setting in ("1", "all"):
        monkeypatch.setenv("LAYERED3D_THREADS", setting)
        sart = problem.residual_backprojection(alpha)
        trans = proj.transmittance_backprojection(alpha, lf.data, weighted=True, curvature=True)
        out[setting] = (sart.backprojection, sart.squared_error, trans.backprojection,
                        trans.curvature, proj.forward(alpha), proj.adjoint(lf.data))
    for a, b in zip(out["1"], out["all"], strict=True):
        assert np.array_equal(a, b)
