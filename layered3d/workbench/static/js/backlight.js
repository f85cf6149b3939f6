// Backlight tab: choose a port (the emulator included) and protocol, connect, switch, dim with
// a fade, live status (polled while the tab is shown). Device problems (unplugged, no
// permission, no answer) are messages in the page naming the cause and what to do; a lost
// device is reopened by the server on each poll, so the page recovers by itself.
import { api, el, fmt, on } from "./common.js";

const host = document.getElementById("backlight-host");
const POLL_MS = 500;        // status poll while the tab is shown
const FADE_POLL_MS = 150;   // ... while the output is fading
const SEND_MS = 150;        // slider: at most one brightness request per this while dragging

// form fields by the API's field names (errors naming a field are shown beside it)
const FIELDS = { port: "bl-port", protocol: "bl-protocol", baud: "bl-baud",
  "boot-timeout": "bl-boot-timeout", "emulator-kind": "bl-emulator-kind",
  "emulator-state": "bl-emulator-state", brightness: "bl-brightness", fade: "bl-fade", on: "bl-on" };

const link = document.createElement("link");
link.rel = "stylesheet"; link.href = "/static/backlight.css";
document.head.append(link);

host.classList.remove("panel");
host.append(el("div", { class: "cols" },
  el("div", { class: "panel narrow", id: "bl-connection" },
    el("h2", { text: "Connection" }),
    el("label", {}, "Port",
      el("div", { class: "row" },
        el("select", { id: "bl-port-select", "aria-label": "serial ports" }),
        el("button", { id: "bl-rescan", type: "button", title: "list the serial ports again" }, "Rescan"))),
    el("label", {}, "Port name, path or pyserial URL",
      el("input", { id: "bl-port", type: "text", spellcheck: "false", placeholder: "/dev/ttyACM0, COM3, emulator" })),
    el("label", {}, "Protocol",
      el("select", { id: "bl-protocol" },
        el("option", { value: "l3d" }, "l3d — the project's firmware (57600 baud)"),
        el("option", { value: "wled" }, "wled — WLED JSON over serial (115200 baud)"))),
    el("div", { class: "grid2" },
      el("label", {}, "Baud rate", el("input", { id: "bl-baud", type: "number", min: "1", step: "1", placeholder: "the protocol's" })),
      el("label", { title: "Uno-class boards reset when the port opens and need about 2 s" }, "Boot wait s",
        el("input", { id: "bl-boot-timeout", type: "number", min: "0", max: "60", step: "any", placeholder: "2.5" }))),
    el("fieldset", { id: "bl-emulator", class: "hidden" },
      el("legend", { text: "Emulator" }),
      el("label", {}, "Device",
        el("select", { id: "bl-emulator-kind" },
          el("option", { value: "model" }, "built-in device model"),
          el("option", { value: "avr" }, "real firmware, simulated ATmega328P (simavr)"))),
      el("label", {}, "Stored state (its EEPROM)",
        el("input", { id: "bl-emulator-state", type: "text", spellcheck: "false" })),
      el("label", { class: "check" }, el("input", { id: "bl-emulator-reset", type: "checkbox" }),
        " start from the factory state (forget the stored one)")),
    el("div", { class: "row" },
      el("button", { id: "bl-connect", class: "primary", type: "button" }, "Connect"),
      el("button", { id: "bl-disconnect", type: "button", disabled: true }, "Disconnect")),
    el("p", { id: "bl-connection-line", class: "muted", text: "Not connected." })),
  el("div", { class: "panel wide", id: "bl-light" },
    el("h2", {}, "Backlight ", el("span", { id: "bl-state", class: "bl-badge off", text: "not connected" })),
    el("div", { id: "bl-problem", class: "bl-problem hidden", role: "alert" },
      el("span", { id: "bl-problem-text" }),
      el("button", { id: "bl-reconnect", type: "button" }, "Reconnect")),
    el("div", { class: "bl-controls" },
      el("div", { class: "row", id: "bl-on" },
        el("span", { class: "bl-label", text: "Power" }),
        el("button", { id: "bl-power-on", type: "button" }, "On"),
        el("button", { id: "bl-power-off", type: "button" }, "Off")),
      el("label", { class: "bl-slider" }, "Brightness %",
        el("div", { class: "row" },
          el("input", { id: "bl-brightness", type: "range", min: "0", max: "100", step: "0.5", value: "0" }),
          el("input", { id: "bl-brightness-value", type: "number", min: "0", max: "100", step: "any", value: "0",
                        "aria-label": "brightness in percent" }))),
      el("label", { class: "bl-fade" }, "Fade time s",
        el("input", { id: "bl-fade", type: "number", min: "0", max: "60", step: "0.1", value: "0" }))),
    el("div", { class: "bl-output" },
      el("div", { class: "bl-lamp", id: "bl-lamp" }),
      el("div", { class: "bl-meter", title: "pale: brightness set; dark: driven now (while fading)" },
        el("div", { id: "bl-meter-set", class: "set" }), el("div", { id: "bl-meter-out", class: "out" })),
      el("span", { id: "bl-meter-text", class: "muted bl-meter-text" })),
    el("h3", {}, "Status ", el("span", { id: "bl-stale", class: "muted hidden", text: "(last known)" })),
    el("dl", { id: "bl-status", class: "facts muted" }, "Connect to a backlight to see its status."),
    el("p", { id: "bl-stats", class: "muted small" }))));

const $ = (id) => document.getElementById(id);
let session = null;       // the server's last answer
let shown = false;        // the tab is shown
let pollTimer = null;
let defaults = { state_files: {} };

// -- errors ---------------------------------------------------------------------------------------
function clearFieldErrors() {
  for (const n of host.querySelectorAll(".field-error")) n.classList.remove("field-error");
  for (const n of host.querySelectorAll(".field-message")) n.remove();
}

// an error naming a field goes beside it; any other in the problem box
function showProblem(err) {
  const message = err && err.message ? err.message : (err && err.error) || String(err);
  const field = err && err.field ? $(FIELDS[err.field]) : null;
  if (field) {
    const label = field.closest("label") || field.parentElement;
    label.classList.add("field-error");
    label.append(el("span", { class: "field-message", role: "alert", text: message }));
  } else {
    problemBox(message, true);
  }
}

function problemBox(message, withReconnect) {
  $("bl-problem").classList.toggle("hidden", !message);
  $("bl-problem-text").textContent = message || "";
  $("bl-reconnect").classList.toggle("hidden", !withReconnect);
}

// -- the session as the page shows it --------------------------------------------------------------
let formFilled = false;  // the form shows the server's connection once (a reloaded page)

function render(s) {
  if (session && session.t !== undefined && s.t !== undefined) {
    if (s.busy) return;             // the device was busy with another request: nothing new
    if (s.t < session.t) return;    // an older answer that arrived late
  }
  session = s;
  if (s.open && !formFilled) {
    formFilled = true;
    $("bl-port").value = s.port;
    $("bl-protocol").value = s.protocol;
    if (s.emulator) $("bl-emulator-kind").value = s.emulator.kind;
    const known = [...$("bl-port-select").options].some((o) => o.value === s.port);
    $("bl-port-select").value = known ? s.port : "";
    portChanged();
  }
  const open = s.open, connected = s.connected;
  $("bl-disconnect").disabled = !open;
  for (const id of ["bl-power-on", "bl-power-off", "bl-brightness", "bl-brightness-value", "bl-fade"])
    $(id).disabled = !connected;
  const st = s.status;
  const badge = $("bl-state");
  if (!open) { badge.textContent = "not connected"; badge.className = "bl-badge off"; }
  else if (s.lost) { badge.textContent = "device lost"; badge.className = "bl-badge lost"; }
  else if (s.problem) { badge.textContent = "not answering"; badge.className = "bl-badge lost"; }
  else { badge.textContent = st && st.power ? "on" : "off"; badge.className = "bl-badge " + (st && st.power ? "on" : "off"); }

  if (s.problem) problemBox(s.problem.error, open);
  else if (open) problemBox("", false);

  const where = s.emulator ? `the emulator (${s.emulator.kind === "avr" ? "real firmware, simulated chip" : "device model"}) on ${s.emulator.tty}`
                           : s.device_port;
  $("bl-connection-line").textContent = !open ? "Not connected." :
    (s.lost ? `Lost ${where}; waiting for it to come back…` :
     `Connected to ${where}` + (s.info ? `: ${s.info.protocol}, firmware ${s.info.firmware}` : "") + ".");

  const box = $("bl-status");
  if (!st) {
    box.className = "facts muted"; box.textContent = "Connect to a backlight to see its status.";
    $("bl-stats").textContent = "";
    lamp(0, 0);
    $("bl-stale").classList.add("hidden");
    return;
  }
  const rows = [
    ["power", st.power ? "on" : "off"],
    ["brightness", `${fmt(st.brightness, 1)} % (level ${st.level} of ${st.pwm_max})`],
    ["output now", `${fmt(st.output, 1)} %`],
    ["gamma", st.gamma === null || st.gamma === undefined ? "n/a (linear)"
      : st.gamma === 1 ? "1.00 (linear)" : `${fmt(st.gamma, 2)} (duty = brightness^${fmt(st.gamma, 2)})`],
    ["firmware", `${st.firmware} (${st.protocol})`],
    ["uptime", st.uptime_s === null ? "n/a" : `${fmt(st.uptime_s, 1)} s`],
    ["port", s.port === "emulator" ? `emulator (${st.port})` : st.port],
  ];
  if (s.emulator && s.emulator.state) rows.push(["stored state", s.emulator.state]);
  box.className = "facts" + (s.lost ? " stale" : "");
  $("bl-stale").classList.toggle("hidden", !s.lost);
  box.replaceChildren(...rows.flatMap(([k, v]) => [el("dt", { text: k }), el("dd", { text: v, "data-key": k })]));
  if (s.stats) {
    const t = s.stats;
    $("bl-stats").textContent = `link: ${t.requests} requests, ${t.retries} retries, ${t.timeouts} timeouts, ` +
      `${t.garbage + t.bad_checksum} damaged lines, ${t.resyncs} resyncs, ${t.reconnects} reconnects`;
  }
  lamp(st.power ? st.brightness : 0, st.output);
  if (!dragging && wanted === null && connected) setSlider(st.brightness);  // no newer value pending
}

function lamp(set, out) {
  $("bl-meter-set").style.width = `${set}%`;
  $("bl-meter-out").style.width = `${out}%`;
  $("bl-meter-text").textContent = session && session.status ? `now ${fmt(out, 1)} % of ${fmt(set, 1)} %` : "";
  const a = Math.max(0, Math.min(1, out / 100));
  $("bl-lamp").style.background = a > 0 ? `rgb(255, ${Math.round(248 - 58 * a)}, ${Math.round(225 - 185 * a)})` : "#e4e6e9";
  $("bl-lamp").style.boxShadow = a > 0 ? `0 0 ${Math.round(6 + 30 * a)}px rgba(255, 190, 40, ${0.3 + 0.7 * a})` : "none";
}

function setSlider(v) {
  $("bl-brightness").value = String(v);
  const box = $("bl-brightness-value");
  if (document.activeElement !== box || box.value === "" || Math.abs(Number(box.value) - v) < 0.06)
    box.value = fmt(v, 1);  // not while the user types another value
}

// -- polling ---------------------------------------------------------------------------------------
function fading(s) {
  const st = s && s.status;
  return st && Math.abs((st.power ? st.brightness : 0) - st.output) > 0.05;
}

async function poll() {
  clearTimeout(pollTimer);
  pollTimer = null;
  try { render(await api("/api/backlight")); }
  catch (err) { problemBox(err.message, false); }
  schedule();
}

function schedule() {
  clearTimeout(pollTimer);
  if (!shown || document.hidden) { pollTimer = null; return; }
  pollTimer = setTimeout(poll, fading(session) ? FADE_POLL_MS : POLL_MS);
}

// -- ports -----------------------------------------------------------------------------------------
async function loadPorts() {
  let data;
  try { data = await api("/api/backlight/ports"); }
  catch (err) { showProblem(err); return; }
  defaults = data;
  const select = $("bl-port-select");
  const current = $("bl-port").value.trim();
  const options = data.ports.map((p) => el("option", { value: p.device },
    p.description && p.description !== "n/a" ? `${p.device} — ${p.description}` : p.device));
  options.push(el("option", { value: data.emulator }, "emulator — try it without a device"));
  options.push(el("option", { value: "" }, "other (type below)"));
  select.replaceChildren(...options);
  const known = [...select.options].some((o) => o.value === current && current);
  const usb = data.ports.find((p) => /USB/i.test(p.hwid));  // a board or adapter on USB
  select.value = known ? current : (current ? "" : (usb ? usb.device : data.emulator));
  if (!current) $("bl-port").value = select.value;
  portChanged();
}

function portChanged() {
  const emulator = $("bl-port").value.trim() === (defaults.emulator || "emulator");
  $("bl-emulator").classList.toggle("hidden", !emulator);
  const kind = $("bl-emulator-kind").value;
  const key = kind === "avr" ? "avr" : $("bl-protocol").value;
  $("bl-emulator-state").placeholder = defaults.state_files[key] || "";
}

// -- actions ---------------------------------------------------------------------------------------
async function act(path, body, button) {
  clearFieldErrors();
  if (button) button.disabled = true;
  try {
    const s = await api(path, { method: "POST", body: body || {} });
    render(s);
    return s;
  } catch (err) {
    showProblem(err);
    poll();  // the session may have changed (lost, closed)
    return null;
  } finally {
    if (button) button.disabled = false;
    if (session) render(session);
    schedule();
  }
}

async function connect() {
  const body = {
    port: $("bl-port").value.trim(), protocol: $("bl-protocol").value,
    baud: $("bl-baud").value.trim() || null, "boot-timeout": $("bl-boot-timeout").value.trim() || null,
  };
  if (body.port === (defaults.emulator || "emulator")) {
    body["emulator-kind"] = $("bl-emulator-kind").value;
    body["emulator-state"] = $("bl-emulator-state").value.trim() || null;
    body["emulator-reset"] = $("bl-emulator-reset").checked;
  }
  problemBox("", false);
  $("bl-connection-line").textContent = `Connecting to ${body.port}…` + (body["emulator-kind"] === "avr"
    ? " (the first time builds the firmware and its simulator: up to a minute)" : "");
  formFilled = true;
  const s = await act("/api/backlight/connect", body, $("bl-connect"));
  if (!s) $("bl-connection-line").textContent = session && session.open ? $("bl-connection-line").textContent : "Not connected.";
}

const fade = () => { const v = $("bl-fade").value.trim(); return v === "" ? null : Number(v); };

// brightness: one request at a time, the latest value wins
let dragging = false, sending = false, wanted = null, sendTimer = null;

async function sendBrightness() {
  clearTimeout(sendTimer); sendTimer = null;
  if (sending || wanted === null) return;
  const value = wanted; wanted = null;
  sending = true;
  try { await act("/api/backlight/brightness", { brightness: value, fade: fade() }); }
  finally { sending = false; }
  if (wanted !== null) sendBrightness();
}

function wantBrightness(value, now) {
  wanted = value;
  if (now) sendBrightness();
  else if (!sendTimer) sendTimer = setTimeout(sendBrightness, SEND_MS);
}

$("bl-port-select").addEventListener("change", () => {
  if ($("bl-port-select").value) $("bl-port").value = $("bl-port-select").value;
  else $("bl-port").focus();
  portChanged();
});
$("bl-port").addEventListener("input", portChanged);
$("bl-protocol").addEventListener("change", portChanged);
$("bl-emulator-kind").addEventListener("change", portChanged);
$("bl-rescan").addEventListener("click", loadPorts);
$("bl-connect").addEventListener("click", connect);
$("bl-disconnect").addEventListener("click", () => act("/api/backlight/disconnect", {}, $("bl-disconnect")).then(() => problemBox("", false)));
$("bl-reconnect").addEventListener("click", () => act("/api/backlight/reconnect", {}, $("bl-reconnect")));
$("bl-power-on").addEventListener("click", () => act("/api/backlight/power", { on: true, fade: fade() }, $("bl-power-on")));
$("bl-power-off").addEventListener("click", () => act("/api/backlight/power", { on: false, fade: fade() }, $("bl-power-off")));

const slider = $("bl-brightness");
slider.addEventListener("pointerdown", () => { dragging = true; });
slider.addEventListener("pointerup", () => { dragging = false; });
slider.addEventListener("input", () => {
  $("bl-brightness-value").value = fmt(Number(slider.value), 1);
  wantBrightness(Number(slider.value), false);
});
slider.addEventListener("change", () => { dragging = false; wantBrightness(Number(slider.value), true); });
$("bl-brightness-value").addEventListener("change", () => {
  const raw = $("bl-brightness-value").value.trim();
  wantBrightness(raw === "" ? raw : Number(raw), true);  // the server checks the range
});

on("tab", (name) => {
  shown = name === "backlight";
  if (shown) { if (!defaults.ports) loadPorts(); poll(); }
  else schedule();
});
document.addEventListener("visibilitychange", () => { if (shown && !document.hidden) poll(); });
render({ open: false, connected: false, lost: false, status: null, problem: null });
