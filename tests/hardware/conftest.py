"""Fixtures of the hardware tests: emulators on pseudo-terminals, the firmware's host build."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from hardware.driver import Backlight
from hardware.emulator import Emulator, Faults, L3DDevice, ProcessDevice

FIRMWARE = Path(__file__).resolve().parents[2] / "hardware" / "firmware"
#: Short timeouts keep the suite fast; the emulator answers in well under a millisecond, but a
#: loaded 2-core CI machine can stall the firmware-core process for a few hundred ms (0.15 s
#: once failed a garbage test there), so the timeout leaves that margin.
FAST = {"timeout": 0.4, "boot_timeout": 1.5, "retries": 4}


def _make_host(build: Path) -> Path:
    base = "-std=c99 -O1 -g -Wall -Wextra -Werror"
    for flags in (base + " -fsanitize=address,undefined -fno-omit-frame-pointer", base):
        proc = subprocess.run(
            ["make", "-s", "-C", str(FIRMWARE), "host", f"BUILD={build}", f"HOST_CFLAGS={flags}"],
            capture_output=True,
            text=True,
        )
        if proc.returncode == 0:
            return build / "l3d_host"
        shutil.rmtree(build, ignore_errors=True)
    raise AssertionError(f"host build of the protocol core failed:\n{proc.stdout}{proc.stderr}")


@pytest.fixture(scope="session")
def host_core(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The firmware's portable core built for the host with gcc (with sanitizers if possible)."""
    return _make_host(tmp_path_factory.mktemp("host-core"))


def make_device(backend: str, host_core: Path | None):
    if backend == "python":
        return L3DDevice()
    assert host_core is not None
    return ProcessDevice([str(host_core)])


@pytest.fixture
def fast() -> dict:
    """Driver options for tests: short timeouts."""
    return dict(FAST)


@pytest.fixture
def new_device(l3d_backend: str, request: pytest.FixtureRequest):
    """Factory of fresh devices of the current backend."""
    core = request.getfixturevalue("host_core") if l3d_backend == "firmware" else None
    return lambda: make_device(l3d_backend, core)


@pytest.fixture(params=["python", "firmware"])
def l3d_backend(request: pytest.FixtureRequest) -> str:
    """Run a test against the Python device model and against the firmware's own core."""
    return request.param


@pytest.fixture
def l3d_emulator(l3d_backend: str, request: pytest.FixtureRequest):
    core = request.getfixturevalue("host_core") if l3d_backend == "firmware" else None
    with Emulator(make_device(l3d_backend, core), faults=Faults(delay_s=0.8)) as emu:
        yield emu


@pytest.fixture
def light(l3d_emulator: Emulator):
    with Backlight(l3d_emulator.port, **FAST) as bl:
        yield bl
