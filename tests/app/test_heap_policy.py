"""The CLI's heap policy (:func:`layered3d.cli.limit_heap_growth`): arrays of a few MiB are
reused from the heap instead of faulting in their pages afresh (what made the output stage
3–4× slower with a fixed 1 MiB mmap threshold), and large arrays still go back to the system
when freed (peak memory stays that of the arrays alive at once)."""

from __future__ import annotations

import ctypes
import subprocess
import sys
import textwrap

import pytest

CHILD = textwrap.dedent("""
    import ctypes, resource, sys
    import numpy as np
    from layered3d.cli import limit_heap_growth
    if sys.argv[1] == "policy":
        limit_heap_growth()
    else:  # the policy before: every array of 1 MiB or more mapped on its own
        ctypes.CDLL(None).mallopt(ctypes.c_int(-3), ctypes.c_int(1 << 20))

    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt

    def rss():
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) * 1024

    x = np.ones(3 << 18, np.float32)  # 3 MiB, as a 512² RGB view
    for _ in range(3):
        y = x * 2
        del y
    before = faults()
    for _ in range(40):  # a new 3 MiB temporary each time, as the per-view work makes
        y = x * 2
        z = y + 1
        del y, z
    new_arrays_faults = faults() - before
    base = rss()
    big = np.ones(64 << 20, np.float32)  # 256 MiB
    del big
    print(new_arrays_faults, rss() - base)
""")


def _child(mode: str) -> tuple[int, int]:
    out = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True,
                         check=True).stdout.split()
    return int(out[0]), int(out[1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc policy")
def test_temporaries_of_a_few_mib_are_reused_and_large_arrays_go_back():
    try:
        has_mallopt = hasattr(ctypes.CDLL(None), "mallopt")
    except OSError:
        has_mallopt = False
    if not has_mallopt:
        pytest.skip("no glibc mallopt here")
    pages = (3 << 20) // 4096
    faults, kept = _child("policy")
    old_faults, _ = _child("old")
    # 80 new 3 MiB arrays: the old policy faulted in every page of each (80 × 768 pages)
    assert old_faults > 40 * pages
    assert faults < 4 * pages, f"{faults} page faults for 80 reused 3 MiB temporaries"
    # a freed 256 MiB array goes back to the system at once
    assert kept < 16 << 20, f"{kept / 2**20:.0f} MiB still resident after freeing 256 MiB"
