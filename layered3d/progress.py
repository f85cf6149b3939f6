"""Terminal progress for solves: a tqdm bar on a terminal, sparse log lines otherwise."""

from __future__ import annotations

import sys
from collections.abc import Callable

from optimize.solvers.base import Step


def solver_progress(total: int, label: str = "SART") -> tuple[Callable[[Step], object], Callable[[], None]]:
    """Return ``(callback, close)``: the callback updates a bar with iteration and PSNR."""
    if sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=total, desc=label, unit="it", leave=True, dynamic_ncols=True)

        def on_step(step: Step) -> None:
            if step.iteration > 0:
                bar.update(step.iteration - bar.n)
            bar.set_postfix(psnr=f"{step.psnr_db:.2f} dB", refresh=False)

        return on_step, bar.close

    every = max(1, total // 5)

    def on_step_plain(step: Step) -> None:
        if step.iteration % every == 0 or step.iteration == total:
            print(f"  {label} iteration {step.iteration:4d}/{total}: {step.psnr_db:6.2f} dB "
                  f"after {step.seconds:.2f} s", file=sys.stderr, flush=True)

    return on_step_plain, lambda: None
