"""``lsq`` within a channel: heartbeats (operator applications, trust-region steps) before the
channel's step completes, throttled, and a cancel that stops a channel part-way and leaves the
channels solved so far (issue 16)."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from optimize.problem import prepare_problem
from optimize.projectors import make_projector
from optimize.scenes import sample_scene
from optimize.solvers.base import Progress, Step, StopRules
from optimize.solvers.registry import make_solver

APPS = "operator applications"


@pytest.fixture(scope="module")
def problem():
    scene = sample_scene("perspective-rgb", (2, 2), (8, 8))  # three channels, ~1 s of lsq
    lf = scene.light_field
    proj = make_projector(lf.geometry, scene.display, lf.views, lf.resolution, "bilinear")
    return prepare_problem(proj, lf.data)


def _lsq(problem, interval: float):
    solver = make_solver("lsq", problem, options={"tol": 1e-3})
    solver.progress_interval = interval
    return solver


def test_heartbeats_come_before_each_channel_completes_with_increasing_counts(problem):
    solver = _lsq(problem, 0.0)  # every operator application
    events: list[Step | Progress] = []
    result = solver.run(StopRules(50), callback=events.append, progress=events.append)
    steps = [e for e in events if isinstance(e, Step)]
    assert [s.iteration for s in steps] == [0, 1, 2, 3] and all(s.iterations == 3 for s in steps)
    assert [h.iteration for h in result.history] == [0, 1, 2, 3]  # heartbeats are not history
    first_done = events.index(steps[1])
    assert any(isinstance(e, Progress) for e in events[:first_done])
    for channel in (1, 2, 3):
        beats = [e for e in events if isinstance(e, Progress) and e.iteration == channel]
        assert len(beats) > 100
        assert {(b.counts["channel"], b.counts["channels"], b.iterations) for b in beats} == \
            {(channel, 3, 3)}
        apps = [b.counts[APPS] for b in beats]
        assert apps == list(range(apps[0], apps[0] + len(apps)))  # one per application
        done = [b.done for b in beats]
        assert done == sorted(done) and all(b.total == 50 for b in beats)
        seconds = [b.seconds for b in beats]
        assert seconds == sorted(seconds)
        # the trust-region steps seen match what lsq_linear reports (nit counts the final test;
        # the last step's gradient comes after the last heartbeat)
        nit = result.info["trf_iterations"][channel - 1]
        assert nit - 2 <= done[-1] <= nit - 1, (done[-1], nit)
        assert beats[0].part.endswith("unconstrained start") and "start" not in beats[-1].part
    assert result.info["channels"] == ["solved"] * 3


def test_heartbeats_are_throttled(problem):
    # the interval a tenth of the solve's own time, so a fast (quiet) machine sees beats too
    seconds = _lsq(problem, 1e9).run(StopRules(50)).final.seconds
    interval = seconds / 10
    solver = _lsq(problem, interval)
    beats: list[Progress] = []
    result = solver.run(StopRules(50), progress=beats.append)
    assert 3 <= len(beats) <= result.final.seconds / interval + 1
    gaps = np.diff([b.seconds for b in beats])
    assert gaps.min() >= interval - 1e-9  # on the clock the beats report
    assert beats[0].seconds >= interval - 1e-9


def test_a_cancel_mid_channel_stops_at_once_and_keeps_the_channels_solved(problem):
    straight = _lsq(problem, 0.5).run(StopRules(50))
    solver = _lsq(problem, 0.0)
    cancel = threading.Event()
    at_cancel: list[int] = []
    seen: list[Progress] = []

    def beat(p: Progress) -> None:
        seen.append(p)
        if p.iteration == 2 and p.counts[APPS] >= 200 and not cancel.is_set():
            at_cancel.append(solver._operator.applications)  # set from inside an application
            cancel.set()

    result = solver.run(StopRules(50), cancel=cancel, progress=beat)
    assert result.stopped_by == "cancelled" and solver.stopped_by == "cancelled"
    # set within a heartbeat, the cancel ends the channel before the application under way
    # (set from elsewhere, within the one in flight)
    assert solver._operator.applications == at_cancel[0]
    assert seen[-1].iteration == 2 and seen[-1].counts[APPS] == at_cancel[0]
    assert [h.iteration for h in result.history] == [0, 1] and solver.iteration == 1
    assert result.info["channels"] == ["solved", "cancelled", "not solved"]
    assert result.info["trf_iterations"] == straight.info["trf_iterations"][:1]
    np.testing.assert_array_equal(result.absorbance[..., 0], straight.absorbance[..., 0])
    assert not result.absorbance[..., 1:].any()  # the rest is clear
    # the state is clean: a later run solves the cancelled channel and the rest from scratch
    again = solver.run(StopRules(50))
    assert [h.iteration for h in again.history] == [0, 1, 2, 3]
    assert again.info["channels"] == ["solved"] * 3 and again.stopped_by == "converged"
    np.testing.assert_array_equal(again.absorbance, straight.absorbance)


def test_a_cancel_set_between_channels_still_stops_before_the_next(problem):
    solver = _lsq(problem, 0.0)
    cancel = threading.Event()

    def on_step(step: Step) -> None:
        if step.iteration == 1:
            cancel.set()

    beats: list[Progress] = []
    result = solver.run(StopRules(50), callback=on_step, cancel=cancel, progress=beats.append)
    assert result.stopped_by == "cancelled" and result.info["channels"][0] == "solved"
    assert result.info["channels"][1:] == ["not solved", "not solved"]
    assert all(b.iteration == 1 for b in beats)


def test_stepping_by_hand_sends_nothing_and_cannot_be_cancelled(problem):
    solver = _lsq(problem, 0.0)
    assert solver.step() and solver.iteration == 1  # heartbeat outside run(): a no-op
    assert solver.channel_states() == ["solved", "not solved", "not solved"]
