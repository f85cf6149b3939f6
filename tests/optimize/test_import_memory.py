"""Opening a 2 GB light field and reading a 256×256 window of all views stays under 300 MB.

The .npy is created with ``open_memmap`` (a sparse file: only the window is written) and
removed even if the test fails; the read runs in a fresh process so that its RSS is its own.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

SHAPE = (9, 9, 1024, 2048, 3)  # float32: 2.04 GB
R0, C0, N = 300, 1000, 256


def test_window_of_2gb_npy_uses_under_300_mb(tmp_path):
    path = tmp_path / "big.npy"
    try:
        mm = np.lib.format.open_memmap(path, mode="w+", dtype=np.float32, shape=SHAPE)
        for i in range(SHAPE[0]):
            for j in range(SHAPE[1]):
                mm[i, j, R0:R0 + N, C0:C0 + N] = (i * SHAPE[1] + j) / 100.0
        mm[4, 5, R0 + 7, C0 + 9] = 0.5
        mm.flush()
        del mm
        assert path.stat().st_size > 2e9
        root = Path(__file__).resolve().parents[2]
        out = subprocess.run(
            [sys.executable, str(root / "tests" / "import_memcheck.py"), str(path), str(R0),
             str(C0), str(N)], capture_output=True, text=True, timeout=120, cwd=root,
            env={**os.environ, "PYTHONPATH": str(root)}, check=False)
        assert out.returncode == 0, out.stderr
        res = json.loads(out.stdout)
        assert res["shape"] == [9, 9, N, N, 3]
        f32 = [float(np.float32(n / 100.0)) for n in range(81)]
        expected = sum(f32) * N * N * 3 + 3 * (0.5 - f32[49])  # view (4, 5) is number 49
        assert abs(res["sum"] - expected) < 1e-6 * expected
        assert res["corner"] == [np.float32(0.21)] * 3  # view (2, 3)
        assert res["peak_mb"] < 300, res
        assert res["rss_growth_mb"] < 300, res
    finally:
        path.unlink(missing_ok=True)
