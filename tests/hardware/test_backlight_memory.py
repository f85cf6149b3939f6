"""The driver over an in-memory device (``MemoryAdapter``): the same protocol as over a
pseudo-terminal, no port — against the Python model, the firmware's own core (host build and
AVR binary in simavr) and WLED."""

from __future__ import annotations

import threading
import time

import pytest

from hardware.adapter import MemoryAdapter
from hardware.driver import Backlight
from hardware.emulator import WLEDDevice
from hardware.errors import BacklightError, DeviceError


@pytest.fixture
def memory_light(new_device, fast, l3d_backend):
    device = new_device()
    if l3d_backend != "avr":
        light = Backlight("memory", adapter=MemoryAdapter(device), **fast)
    else:  # simavr runs slower than the chip on a loaded machine (load 8: no VER reply
        # within 0.4 s, 5 tries; load 12: no banner within 3 s); a quick simulator answers
        # at once, so the bounds cost nothing there
        fast.update(timeout=2.0, boot_timeout=10.0)
        try:
            light = Backlight("memory", adapter=MemoryAdapter(device), **fast)
        except BacklightError:
            # starved of CPU (the suite at -n 4 on 2 cores, load 12) the simulated chip's
            # boot output reached the driver garbled twice in six suite runs (bad checksums,
            # unreadable lines): one fresh chip more, the tests then run on it
            device.close()
            device = new_device()
            light = Backlight("memory", adapter=MemoryAdapter(device), **fast)
    with light:
        yield light, device
    device.close()


def test_banner_and_every_command_in_memory(memory_light, firmware_version):
    light, _device = memory_light
    assert light.info is not None and light.info.protocol == "l3d/2"
    assert light.info.firmware == firmware_version
    assert light.adapter.port == "memory://l3d"
    st = light.status()
    assert (st.power, st.level, st.output) == (False, 0, 0)
    st = light.set_brightness(70)
    assert st.level == round(0.7 * 1023) and not st.power
    assert light.on().output == pytest.approx(70, abs=100 / 1023)
    light.power = False
    assert light.power is False and light.status().output == 0
    assert light.set_brightness(0.01).level == 1


def test_fade_in_memory(memory_light):
    light, _device = memory_light
    light.set_brightness(100)
    light.on()
    t0 = time.monotonic()
    assert light.set_brightness(0, fade=0.4).level == 0
    mids = []
    while time.monotonic() - t0 < 0.3:
        mids.append(light.status().output)
    assert any(0 < m < 100 for m in mids), mids
    time.sleep(0.25)
    assert light.status().output == 0


def test_invalid_values_send_nothing_in_memory(memory_light):
    light, _device = memory_light
    before = bytes(light.adapter.written)
    for bad in (-0.1, 100.5, "50"):
        with pytest.raises((ValueError, TypeError)):
            light.set_brightness(bad)
    assert bytes(light.adapter.written) == before


def test_threads_share_one_backlight_in_memory(memory_light):
    light, _device = memory_light
    errors: list[BaseException] = []

    def work(level: float) -> None:
        try:
            for _ in range(20):
                light.set_brightness(level)
                light.status()
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(lv,)) for lv in (10.0, 50.0, 90.0)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert not errors and light.stats.retries == 0


def test_wled_in_memory():
    device = WLEDDevice()
    with Backlight("memory", protocol="wled", adapter=MemoryAdapter(device),
                   timeout=0.5, boot_timeout=1.0, retries=2) as light:
        light.set_brightness(40)
        st = light.on()
        assert st.power and st.brightness == pytest.approx(40, abs=0.5)
        light.power = False
        assert light.status().power is False


def test_a_closed_memory_adapter_refuses_io():
    adapter = MemoryAdapter(WLEDDevice())
    with pytest.raises(Exception, match="memory://wled is not open"):
        adapter.write(b"{}")


def test_device_error_in_memory(memory_light):
    light, _device = memory_light
    with pytest.raises(DeviceError, match="out of range"):
        light.protocol.exchange("PWM", 5000)
    with pytest.raises(DeviceError, match="unknown command"):
        light.protocol.exchange("FOO")
    assert light.status().level == 0  # still in sync
