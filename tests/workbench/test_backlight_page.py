"""The Backlight tab in a real browser, against emulated backlights on real pseudo-terminals.

The page connects, switches, dims with a fade and shows the live status; what it did is read
back from the device through the library (:class:`hardware.Backlight`, or the emulator's
stored state). Unplugging (the emulator stopped), a port that does not exist, one that cannot
be opened, a device that does not answer: a message in the page naming the cause, and the
page recovers when the device is back. The API refuses bad values naming the field.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from pathlib import Path

import httpx
import pytest

from hardware import Backlight, PortBusyError
from hardware.avrsim import missing_tools
from hardware.emulator import Emulator, L3DDevice, WLEDDevice, load_device_state
from tests.support import skip_or_fail_under_ci
from tests.workbench.conftest import SCREENSHOTS, start_server

try:
    from playwright.sync_api import expect
except ImportError:  # the page tests' browser fixture then fails (CI) or skips; the API tests run
    expect = None
else:
    expect.set_options(timeout=10_000)  # a loaded 2-core machine: serial replies can come late

#: A file the kernel refuses to open for writing, to root too (procfs sysctl permissions):
#: a real EACCES, as a serial port of the ``dialout`` group gives a user outside it.
READ_ONLY_FILE = "/proc/sys/kernel/osrelease"


@pytest.fixture(autouse=True)
def _state_home(tmp_path, monkeypatch):
    """Keep emulator state files of the test out of the user's ``~/.local/state``."""
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))


@pytest.fixture
def client(workbench):
    """An API client of the module's workbench; disconnects the backlight at the end (list it
    before ``page``, so the page's screenshot shows the test's last state)."""
    with httpx.Client(base_url=workbench.url, headers={"X-Workbench-Token": workbench.token},
                      timeout=30) as c:
        yield c
        c.post("/api/backlight/disconnect")  # leave the module's workbench without a device


@pytest.fixture
def emulator(tmp_path):
    """An emulated l3d backlight on a pseudo-terminal of this process (stored state kept
    across resets, as the firmware's EEPROM); ``.port`` stays the same after a restart."""
    link_dir = tmp_path / "tty"
    link_dir.mkdir()
    emu = Emulator(L3DDevice(persist=True), link_dir=str(link_dir)).start()
    holder = {"emu": emu}
    yield holder
    holder["emu"].stop()


def _server_errors(page) -> list[str]:
    """The requests of ``page`` answered with a 5xx other than the API's 503 (device away)."""
    failed: list[str] = []
    page.on("response", lambda r: failed.append(f"{r.status} {r.url}")
            if r.status >= 500 and r.status != 503 else None)
    return failed


def _open_tab(page) -> None:
    page.click("#tabs button[data-tab=backlight]")
    expect(page.locator("#tab-backlight")).to_be_visible()
    expect(page.locator("#bl-port-select option")).not_to_have_count(0)


def _shot(page, name: str) -> None:
    SCREENSHOTS.mkdir(exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"), full_page=True)


def _status(page, key: str) -> str:
    return page.locator(f'#bl-status dd[data-key="{key}"]').inner_text()


def _percent(text: str) -> float:
    m = re.match(r"\s*([0-9.]+) %", text)
    assert m, text
    return float(m.group(1))


def _connect(page, port: str, protocol: str = "l3d") -> None:
    page.select_option("#bl-port-select", "")  # other (type below)
    page.fill("#bl-port", port)
    page.select_option("#bl-protocol", protocol)
    page.click("#bl-connect")


def test_drive_an_emulated_backlight_through_the_page(client, emulator, page):
    port = emulator["emu"].port
    failed = _server_errors(page)
    _open_tab(page)
    _connect(page, port)
    expect(page.locator("#bl-connection-line")).to_contain_text(f"Connected to {port}: l3d/2")
    expect(page.locator("#bl-state")).to_have_text("off")

    page.click("#bl-power-on")
    expect(page.locator("#bl-state")).to_have_text("on")
    expect(page.locator('#bl-status dd[data-key="power"]')).to_have_text("on")

    # drag the slider to about 70 % with a 1.5 s fade; the output climbs while the page looks
    page.fill("#bl-fade", "1.5")
    box = page.locator("#bl-brightness").bounding_box()
    assert box is not None
    y = box["y"] + box["height"] / 2
    page.mouse.move(box["x"] + 2, y)
    page.mouse.down()
    page.mouse.move(box["x"] + 0.7 * box["width"], y, steps=8)
    page.mouse.up()
    target = float(page.locator("#bl-brightness").input_value())
    assert 55 < target < 85, target
    seen: list[float] = []
    end = time.monotonic() + 4
    while time.monotonic() < end:
        seen.append(_percent(_status(page, "output now")))
        if len(seen) == 3:
            _shot(page, "backlight_fading")
        if abs(seen[-1] - target) < 0.2 and _percent(_status(page, "brightness")) == \
                pytest.approx(target, abs=0.2):
            break
        time.sleep(0.08)
    assert any(2 < v < target - 2 for v in seen), f"no value between 0 and {target}: {seen}"
    assert seen[-1] == pytest.approx(target, abs=0.2), seen
    assert seen == sorted(seen), f"the fade went down: {seen}"
    shown = _percent(_status(page, "brightness"))

    # what the device holds, read back through the library once the page lets the port go
    page.click("#bl-disconnect")
    expect(page.locator("#bl-connection-line")).to_have_text("Not connected.")
    with Backlight(port) as light:
        st = light.status()
    assert st.power is True
    assert st.brightness == pytest.approx(shown, abs=0.1)
    assert st.brightness == pytest.approx(target, abs=0.1)

    # unplug: the emulator stops, its pseudo-terminal vanishes mid-session
    _connect(page, port)
    expect(page.locator("#bl-state")).to_have_text("on")
    emulator["emu"].stop()
    problem = page.locator("#bl-problem")
    expect(problem).to_be_visible(timeout=5000)
    expect(problem).to_contain_text(f"serial port {port} disconnected")
    expect(problem).to_contain_text("reconnects by itself when the port is back")
    expect(page.locator("#bl-state")).to_have_text("device lost")
    expect(page.locator("#bl-power-on")).to_be_disabled()
    _shot(page, "backlight_unplugged")
    page.click("#bl-reconnect")  # still away: says so, the page stays usable
    expect(problem).to_contain_text("disconnected")

    # plugged back in (the same port name): the page recovers by itself, the state restored
    Path(port).parent.mkdir(exist_ok=True)
    emulator["emu"] = Emulator(emulator["emu"].device, link_dir=str(Path(port).parent)).start()
    expect(page.locator("#bl-state")).to_have_text("on", timeout=8000)
    expect(problem).to_be_hidden()
    expect(page.locator("#bl-connection-line")).to_contain_text("Connected to")
    assert _percent(_status(page, "brightness")) == pytest.approx(target, abs=0.2)
    page.click("#bl-power-off")
    expect(page.locator("#bl-state")).to_have_text("off")
    assert emulator["emu"].device.power is False
    assert not failed


def test_the_built_in_emulator_keeps_its_state_and_survives_an_unplug(client, workbench,
                                                                         tmp_path, page):
    state = tmp_path / "emu-state.json"
    failed = _server_errors(page)
    _open_tab(page)
    page.select_option("#bl-port-select", "emulator")
    expect(page.locator("#bl-emulator")).to_be_visible()
    page.select_option("#bl-protocol", "wled")
    page.fill("#bl-emulator-state", str(state))
    page.click("#bl-connect")
    expect(page.locator("#bl-connection-line")).to_contain_text("the emulator (device model)")
    expect(page.locator('#bl-status dd[data-key="firmware"]')).to_contain_text("wled")
    page.click("#bl-power-on")
    expect(page.locator("#bl-state")).to_have_text("on")
    page.fill("#bl-fade", "0")
    page.fill("#bl-brightness-value", "25")
    page.press("#bl-brightness-value", "Enter")
    expect(page.locator('#bl-status dd[data-key="brightness"]')).to_contain_text("25.1 %")
    assert abs(float(page.locator("#bl-brightness").input_value()) - 25) <= 0.5  # the slider too

    session = workbench.bench.cache["backlight"]
    # a device that stops answering: a message, then back to normal when it answers again
    # every attempt (1 + 3 retries) of two status requests: "not answering" for about 4 s
    session.emulator.inject("drop", 8)
    page.wait_for_function("""() => {
        const text = document.getElementById("bl-problem-text").textContent;
        return document.getElementById("bl-state").textContent === "not answering"
            && text.includes("no valid WLED JSON reply")
            && text.includes("Check that the device is powered");
    }""", timeout=15000)
    _shot(page, "backlight_not_answering")
    problem = page.locator("#bl-problem")
    expect(problem).to_be_hidden(timeout=15000)
    expect(page.locator("#bl-state")).to_have_text("on")

    session.emulator.unplug()
    expect(page.locator("#bl-problem")).to_contain_text("disconnected", timeout=5000)
    session.emulator.plug_in()
    expect(page.locator("#bl-problem")).to_be_hidden(timeout=8000)
    expect(page.locator("#bl-state")).to_have_text("on")

    page.click("#bl-disconnect")
    expect(page.locator("#bl-connection-line")).to_have_text("Not connected.")
    device = WLEDDevice()
    assert load_device_state(device, state)  # the stored state, read back by the library
    assert device.bri == round(0.25 * 255)
    assert not failed


def test_a_reloaded_page_shows_the_connection_the_server_holds(client, emulator, page):
    port = emulator["emu"].port
    r = client.post("/api/backlight/connect", json={"port": port})
    assert r.status_code == 200, r.text
    client.post("/api/backlight/power", json={"on": True})
    _open_tab(page)
    expect(page.locator("#bl-state")).to_have_text("on")
    expect(page.locator("#bl-port")).to_have_value(port)
    page.reload()
    _open_tab(page)
    expect(page.locator("#bl-state")).to_have_text("on")
    expect(page.locator("#bl-port")).to_have_value(port)
    expect(page.locator("#bl-power-off")).to_be_enabled()


def test_the_real_firmware_in_a_simulated_chip_through_the_page(client, workbench, tmp_path,
                                                               monkeypatch, page):
    missing = missing_tools()
    if missing:
        skip_or_fail_under_ci(f"the AVR simulation needs {', '.join(missing)}")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))  # the build goes here
    image = tmp_path / "eeprom.bin"
    _open_tab(page)
    page.select_option("#bl-port-select", "emulator")
    page.select_option("#bl-protocol", "l3d")
    page.select_option("#bl-emulator-kind", "avr")
    page.fill("#bl-emulator-state", str(image))
    page.click("#bl-connect")
    expect(page.locator("#bl-connection-line")).to_contain_text(
        "real firmware, simulated chip", timeout=120000)
    expect(page.locator('#bl-status dd[data-key="firmware"]')).to_have_text("1.1.0 (l3d/2)")
    page.click("#bl-power-on")
    page.fill("#bl-fade", "0")
    page.fill("#bl-brightness-value", "50")
    page.press("#bl-brightness-value", "Enter")
    expect(page.locator('#bl-status dd[data-key="output now"]')).to_have_text("50.0 %")
    chip = workbench.bench.cache["backlight"].emulator.device
    sample = chip.wait_pwm(lambda s: s.mode == "pwm" and s.ocr == 512, timeout=5)
    assert sample.duty == pytest.approx(0.5, abs=0.001)  # the MOSFET gate, as the chip drives it
    _shot(page, "backlight_avr")
    page.click("#bl-disconnect")
    expect(page.locator("#bl-connection-line")).to_have_text("Not connected.")
    assert image.stat().st_size == 1024  # the chip's EEPROM, kept for the next session


def _held_then_stopped(workspace: Path, connect: dict) -> dict:
    """Start a workbench, connect it to ``connect``, stop it as Ctrl-C does; its answer."""
    running, server, thread = start_server(workspace)
    try:
        with httpx.Client(base_url=running.url, timeout=30,
                          headers={"X-Workbench-Token": running.token}) as c:
            r = c.post("/api/backlight/connect", json=connect)
            assert r.status_code == 200, r.text
            if connect["port"] != "emulator":
                with pytest.raises(PortBusyError):
                    Backlight(connect["port"])  # held by the workbench
            return r.json()
    finally:
        server.should_exit = True  # type: ignore[attr-defined]
        thread.join(10)
        running.bench.close()  # type: ignore[attr-defined]  # what Ctrl-C does after the server


def test_stopping_the_workbench_releases_the_port(tmp_path, emulator):
    port = emulator["emu"].port
    _held_then_stopped(tmp_path / "ws1", {"port": port})
    with Backlight(port) as light:  # free again
        assert light.status().power is False
    state = tmp_path / "s.json"
    held = _held_then_stopped(tmp_path / "ws2", {"port": "emulator", "emulator-state": str(state)})
    assert not Path(held["emulator"]["tty"]).exists()  # the built-in emulator stopped
    assert load_device_state(L3DDevice(), state)  # and kept its state


def test_ports_that_cannot_be_used_give_inline_errors(client, tmp_path, emulator, page):
    _open_tab(page)
    port_label = page.locator("label:has(#bl-port)")

    with Backlight(emulator["emu"].port):  # another program holds it
        _connect(page, emulator["emu"].port)
        expect(port_label.locator(".field-message")).to_contain_text(
            f"serial port {emulator['emu'].port} is busy: another program")

    _connect(page, "/dev/no-such-backlight")
    expect(port_label.locator(".field-message")).to_contain_text(
        "serial port /dev/no-such-backlight not found (is the device plugged in?")

    _connect(page, READ_ONLY_FILE)
    expect(port_label.locator(".field-message")).to_contain_text(
        f"permission denied opening {READ_ONLY_FILE}: add your user to the 'dialout' group")
    _shot(page, "backlight_permission")

    _connect(page, str(tmp_path))
    expect(port_label.locator(".field-message")).to_contain_text(
        f"cannot open serial port {tmp_path}")

    # a port where nothing answers: a pseudo-terminal nobody serves
    master, slave = os.openpty()
    try:
        page.fill("#bl-boot-timeout", "0.2")
        _connect(page, os.ttyname(slave))
        message = page.locator("label:has(#bl-protocol) .field-message")
        expect(message).to_contain_text("no READY banner", timeout=10000)
        expect(message).to_contain_text("choose the protocol wled")
    finally:
        os.close(slave)
        os.close(master)
    expect(page.locator("#bl-connection-line")).to_have_text("Not connected.")
    expect(page.locator("#bl-connect")).to_be_enabled()
    assert client.get("/api/backlight").json()["open"] is False


# -- the API without a page ------------------------------------------------------------------------
@pytest.mark.parametrize(("body", "field", "words"), [
    ({"brightness": 120}, "brightness", "0..100"),
    ({"brightness": -1}, "brightness", "0..100"),
    ({"brightness": "abc"}, "brightness", "must be a number"),
    ({"brightness": math.nan}, "brightness", "0..100"),
    ({"brightness": True}, "brightness", "must be a number"),
    ({}, "brightness", "must be a number"),
    ({"brightness": 50, "fade": "slow"}, "fade", "seconds"),
])
def test_bad_brightness_values_name_the_field(client, body, field, words):
    r = client.post("/api/backlight/brightness", json=body) if not any(
        isinstance(v, float) and math.isnan(v) for v in body.values()) else \
        client.post("/api/backlight/brightness", content=b'{"brightness": NaN}',
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 400, r.text
    assert r.json()["field"] == field
    assert words in r.json()["error"]


@pytest.mark.parametrize(("path", "body", "field"), [
    ("/api/backlight/connect", {"port": ""}, "port"),
    ("/api/backlight/connect", {"port": "emulator", "protocol": "dmx"}, "protocol"),
    ("/api/backlight/connect", {"port": "emulator", "baud": 0}, "baud"),
    ("/api/backlight/connect", {"port": "emulator", "baud": 9600.5}, "baud"),
    ("/api/backlight/connect", {"port": "emulator", "baud": math.inf}, "baud"),
    ("/api/backlight/connect", {"port": "emulator", "boot-timeout": -1}, "boot-timeout"),
    ("/api/backlight/connect", {"port": "emulator", "emulator-kind": "qemu"}, "emulator-kind"),
    ("/api/backlight/connect", {"port": "emulator", "protocol": "wled", "emulator-kind": "avr"},
     "protocol"),
    ("/api/backlight/power", {"on": "yes"}, "on"),
])
def test_bad_connection_values_name_the_field(client, path, body, field):
    r = client.post(path, content=json.dumps(body).encode(),  # "Infinity": a hand-made request
                    headers={"Content-Type": "application/json"})
    assert r.status_code == 400, r.text
    assert r.json()["field"] == field
    assert "Traceback" not in r.text


def test_the_api_without_a_device_and_with_one(client, tmp_path):
    r = client.post("/api/backlight/power", json={"on": True})
    assert r.status_code == 409 and r.json()["field"] == "port"
    assert "Connect" in r.json()["error"]
    state = tmp_path / "s.json"
    state.write_text("not json")
    r = client.post("/api/backlight/connect", json={"port": "emulator", "emulator-state": str(state)})
    assert r.status_code == 400 and r.json()["field"] == "emulator-state"
    assert str(state) in r.json()["error"]
    r = client.post("/api/backlight/connect", json={"port": "emulator", "emulator-reset": True,
                                                    "emulator-state": str(state)})
    assert r.status_code == 200, r.text
    assert r.json()["connected"] and r.json()["emulator"]["state"] == str(state)
    r = client.post("/api/backlight/brightness", json={"brightness": 60, "fade": 61})
    assert r.status_code == 400 and r.json()["field"] == "fade" and "0..60" in r.json()["error"]
    r = client.post("/api/backlight/brightness", json={"brightness": 60, "fade": 0})
    assert r.status_code == 200 and r.json()["status"]["brightness"] == pytest.approx(60, abs=0.1)
    assert r.json()["status"]["power"] is False  # dimming does not switch on
    r = client.post("/api/backlight/power", json={"on": True, "fade": 0.2})
    assert r.json()["status"]["power"] is True
    st = client.get("/api/backlight").json()["status"]
    assert st["power"] is True and st["brightness"] == pytest.approx(60, abs=0.1)
    ports = client.get("/api/backlight/ports").json()
    assert ports["emulator"] == "emulator" and set(ports["protocols"]) == {"l3d", "wled"}
    assert all("device" in p for p in ports["ports"])
    client.post("/api/backlight/disconnect")
    device = L3DDevice()
    assert load_device_state(device, state)
    assert device.power and device.level == round(0.6 * device.pwm_max)
