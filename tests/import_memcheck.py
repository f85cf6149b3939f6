"""Child process of the memory test: open a memory-mapped .npy lazily and read one window of
all views; prints JSON with the tracemalloc peak, the RSS growth and a checksum."""

from __future__ import annotations

import json
import sys
import time
import tracemalloc

import numpy as np

from optimize.formats import open_light_field


def rss_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    path, r0, c0, size = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    before = rss_mb()
    tracemalloc.start()
    t0 = time.perf_counter()
    lf = open_light_field(path)
    win = lf.read_window((r0, r0 + size), (c0, c0 + size))
    seconds = time.perf_counter() - t0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    after = rss_mb()
    print(json.dumps({"shape": list(win.shape), "peak_mb": peak / 2**20,
                      "rss_growth_mb": after - before, "seconds": seconds,
                      "sum": float(win.sum(dtype=np.float64)),
                      "corner": win[2, 3, 0, 0].tolist(), "views": list(lf.views)}))


if __name__ == "__main__":
    main()
