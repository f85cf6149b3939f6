"""A callback-driven iteration (scipy's ``minimize``) turned into steps.

scipy's optimisers run to the end and report each iteration to a callback; a
:class:`~optimize.solvers.base.Solver` must instead advance one iteration per call.
:class:`PausedIterations` runs the optimiser in a worker thread that stops in its callback
until the next :meth:`PausedIterations.next`: one thread runs at a time, so the optimiser's
numerics are those of a plain call.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

import numba


class PausedIterations:
    """Run ``run(callback)`` one iteration at a time.

    Parameters
    ----------
    run
        Starts the optimiser with the given callback (called with scipy's
        ``intermediate_result`` after every iteration) and returns its result.

    Attributes
    ----------
    finished
        The optimiser has returned (by itself, or after :meth:`close`).
    result
        What ``run`` returned (``None`` until it did).
    """

    def __init__(self, run: Callable[[Callable[[object], None]], object]) -> None:
        self._run = run
        self._go: queue.Queue[bool] = queue.Queue()
        self._out: queue.Queue[tuple[str, object]] = queue.Queue()
        self._thread: threading.Thread | None = None
        self.finished = False
        self.result: object = None

    def _worker(self, threads: int) -> None:
        numba.set_num_threads(threads)  # the caller's thread count (it is per thread)

        def callback(intermediate_result: object) -> None:
            self._out.put(("step", intermediate_result))
            if not self._go.get():
                raise StopIteration  # scipy ends the optimisation and returns

        try:
            if self._go.get():
                self.result = self._run(callback)
            self._out.put(("end", None))
        except BaseException as exc:  # handed to the caller's thread
            self._out.put(("error", exc))

    def next(self) -> object | None:
        """Let the optimiser run to its next iteration; return scipy's ``intermediate_result``
        (valid until the next call), or ``None`` where it ended by itself. An exception in
        the optimiser is raised here."""
        if self.finished:
            return None
        if self._thread is None:
            self._thread = threading.Thread(target=self._worker, args=(numba.get_num_threads(),),
                                            name="paused-iterations", daemon=True)
            self._thread.start()
        self._go.put(True)
        kind, value = self._out.get()
        if kind == "step":
            return value
        self.finished = True
        if kind == "error":
            raise value  # type: ignore[misc]
        return None

    def close(self) -> None:
        """End the optimiser (it returns from its next callback) and its thread."""
        if self._thread is not None and not self.finished:
            self._go.put(False)
            while True:
                kind, _value = self._out.get()
                if kind != "step":
                    break
            self._thread.join()
        self.finished = True
