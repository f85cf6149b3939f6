"""Fixtures of the hardware tests: emulators on pseudo-terminals, the firmware's host build,
the AVR build in a simulated ATmega328P."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

from hardware.avrsim import AVRBuild, AVRDevice, build_avr_sim, missing_tools
from hardware.driver import Backlight
from hardware.emulator import Device, Emulator, Faults, L3DDevice, ProcessDevice
from tests.support import skip_or_fail_under_ci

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


@pytest.fixture(scope="session")
def avr_sim(tmp_path_factory: pytest.TempPathFactory) -> AVRBuild:
    """The AVR firmware and its simavr harness, built once (skipped without simavr, except
    under CI)."""
    missing = missing_tools()
    if missing:
        skip_or_fail_under_ci(f"the AVR simulation needs {', '.join(missing)} "
                              "(apt-get install gcc-avr avr-libc simavr libsimavr-dev libelf-dev)")
    return build_avr_sim(tmp_path_factory.mktemp("avr-sim"))



def device_factory(backend: str, request: pytest.FixtureRequest) -> Callable[[], Device]:
    """Fresh devices of ``backend``: the Python model, the host-built core, the AVR binary."""
    if backend == "python":
        return L3DDevice
    if backend == "firmware":
        core = request.getfixturevalue("host_core")
        return lambda: ProcessDevice([str(core)])
    build = request.getfixturevalue("avr_sim")
    return lambda: AVRDevice(build)


@pytest.fixture
def fast() -> dict:
    """Driver options for tests: short timeouts."""
    return dict(FAST)


@pytest.fixture
def new_device(l3d_backend: str, request: pytest.FixtureRequest) -> Callable[[], Device]:
    """Factory of fresh devices of the current backend."""
    return device_factory(l3d_backend, request)


@pytest.fixture(params=["python", "firmware", "avr"])
def l3d_backend(request: pytest.FixtureRequest) -> str:
    """Run a test against the Python device model, the firmware's core built for the host,
    and the AVR firmware itself in a simulated ATmega328P."""
    return request.param


@pytest.fixture
def firmware_version(l3d_backend: str) -> str:
    """The version string the current backend reports."""
    return {"python": "1.1.0-emu", "firmware": "1.1.0-host", "avr": "1.1.0"}[l3d_backend]


@pytest.fixture
def l3d_emulator(new_device: Callable[[], Device]):
    with Emulator(new_device(), faults=Faults(delay_s=0.8)) as emu:
        yield emu


@pytest.fixture
def light(l3d_emulator: Emulator):
    with Backlight(l3d_emulator.port, **FAST) as bl:
        yield bl
