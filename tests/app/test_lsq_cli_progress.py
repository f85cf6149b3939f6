"""The README's ``lsq`` example, run as a user runs it: progress lines while the one channel
solves, not only at its end (issue 16)."""

from __future__ import annotations

import itertools
import json
import os
import re
import subprocess
import sys

BEAT = re.compile(r"^  LSQ iteration +1/1 under way: channel 1/1(, unconstrained start)?: "
                  r"(\d+)/50 trust-region steps, ([\d,]+) operator applications, ([\d.]+) s$")


def test_the_readme_lsq_example_shows_progress_within_the_channel(tmp_path):
    out = tmp_path / "lsq-out"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    # the README's command at a smaller resolution (about 5 s of solving instead of 17)
    done = subprocess.run([sys.executable, "-m", "layered3d", "optimize", "sample:oblique-grey",
                           "--grid", "3", "3", "--resolution", "16", "--solver", "lsq",
                           "--out", str(out)], env=env, capture_output=True, text=True,
                          timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    lines = done.stderr.splitlines()
    solve = [n for n, line in enumerate(lines) if line.startswith("  LSQ iteration")]
    assert lines[solve[0]].startswith("  LSQ iteration    0/1:")  # lsq's own count: 1 channel
    assert lines[solve[-1]].startswith("  LSQ iteration    1/1:")
    beats = [BEAT.match(lines[n]) for n in solve[1:-1]]
    assert len(beats) >= 2 and all(beats), lines[solve[0]:solve[-1] + 1]
    steps = [int(m.group(2)) for m in beats if m]
    apps = [int(m.group(3).replace(",", "")) for m in beats if m]
    seconds = [float(m.group(4)) for m in beats if m]
    assert steps == sorted(steps) and steps[-1] > 0
    assert apps == sorted(apps) and len(set(apps)) == len(apps)
    # at most one line a second off a terminal
    assert all(b - a >= 0.9 for a, b in itertools.pairwise(seconds)), seconds
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["iterations"] == 1 and metrics["stopped_by"] == "converged"
    history = (out / "history.csv").read_text().splitlines()
    assert len(history) == 3  # header, iteration 0, the channel: heartbeats are not history
