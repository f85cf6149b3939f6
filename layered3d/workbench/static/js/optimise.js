// Optimise tab: run solves as background jobs, watch PSNR against time live, cancel.
import { api, clearErrors, collectOptions, el, emit, fmt, on, showError, showTab, state, status } from "./common.js";

const $ = (id) => document.getElementById(id);
let chart = null, stream = null, watched = null;
// The chart keeps every iterate up to MAX_POINTS; a longer solve keeps every stride-th one
// (the stride doubles each time the chart fills) plus the latest, so a 100,000-iteration job
// draws a chart of the same size as a 2,000-iteration one.
const MAX_POINTS = 2000;
const points = { i: [], s: [], psnr: [] };
let stride = 1, latest = null, drawPending = false, progressText = null;

function addPoint(e) {
  if (e.i % stride === 0 || !points.i.length) {
    points.i.push(e.i); points.s.push(e.s); points.psnr.push(e.psnr); latest = null;
    if (points.i.length > MAX_POINTS) {
      stride *= 2;
      const keep = points.i.map((i, k) => i % stride === 0 || k === 0);
      for (const key of ["i", "s", "psnr"]) points[key] = points[key].filter((_, k) => keep[k]);
    }
  } else {
    latest = e;
  }
}

// at most five redraws a second: a fast solve sends hundreds of iterates a second, and drawing
// each would take the CPU the solve needs (a 2-core machine ran the solve 10× slower)
const REDRAW_MS = 200;
let lastDraw = 0;

function scheduleRedraw() {
  if (drawPending) return;
  drawPending = true;
  const wait = Math.max(0, lastDraw + REDRAW_MS - performance.now());
  setTimeout(() => requestAnimationFrame(() => {
    drawPending = false;
    lastDraw = performance.now();
    redraw();
    if (progressText !== null) { $("job-progress").textContent = progressText; progressText = null; }
  }), wait);
}

function makeChart() {
  const host = $("psnr-chart");
  const width = Math.max(400, host.clientWidth || 800);
  chart = new uPlot({
    width, height: 320, title: "",
    scales: { x: { time: false } },
    axes: [{ label: "seconds (solve)" }, { label: "PSNR dB (solver model)" }],
    legend: { show: false },
    series: [{ label: "s" }, { label: "PSNR", stroke: "#1f6feb", width: 2, points: { show: true, size: 4 } }],
  }, [[], []], host);
}

function redraw() {
  if (!chart) makeChart();
  const s = latest ? [...points.s, latest.s] : points.s.slice();
  const psnr = latest ? [...points.psnr, latest.psnr] : points.psnr.slice();
  chart.setData([s, psnr]);
}

function eta(job, step) {
  const plan = job.plan || {};
  if (!step || step.i === 0) return "";
  const perIt = step.s / step.i;
  const left = [];
  const iterations = step.n || plan.iterations;
  if (iterations) left.push((iterations - step.i) * perIt);
  if (plan.time_budget) left.push(plan.time_budget - step.s);
  if (!left.length) return "";
  return `, ETA ${fmt(Math.max(0, Math.min(...left)), 1)} s`;
}

export function watch(job) {
  if (stream) stream.close();
  watched = job.id;
  points.i = []; points.s = []; points.psnr = []; stride = 1; latest = null; progressText = null;
  redraw();
  $("job-events").textContent = "";
  $("job-progress").textContent = job.state === "queued" ? "queued: starts when the jobs before it end" : job.state;
  stream = new EventSource(`/api/jobs/${job.id}/events`);
  const planned = job.plan && job.plan.iterations ? `/${job.plan.iterations}` : "";
  // a step or heartbeat may carry the solve's own iteration count (lsq: one per channel)
  const total = (e) => (e.n ? `/${e.n}` : planned);
  stream.onmessage = (msg) => {
    const e = JSON.parse(msg.data);
    if (e.t === "step") {
      addPoint(e);
      progressText = `iteration ${e.i}${total(e)}, ${fmt(e.psnr, 2)} dB after ${fmt(e.s, 2)} s${eta(job, e)}`;
      scheduleRedraw();
    } else if (e.t === "progress") {  // a heartbeat within a long iteration: not a chart point
      progressText = `iteration ${e.i}${total(e)} under way: ${e.text}`;
      scheduleRedraw();
    } else if (e.t === "stage") {
      $("job-events").textContent += `${e.text} …\n`;
    } else if (e.t === "plan") {
      $("job-events").textContent += `plan: ${e.plan.rays.toLocaleString()} rays, ~${fmt(e.plan.estimated_seconds, 1)} s\n`;
    } else if (e.t === "done") {
      $("job-events").textContent += `done: ${fmt(e.psnr_as_printed_db, 2)} dB as printed, ${fmt(e.psnr_model_db, 2)} dB solver model; ${e.iterations} iterations in ${fmt(e.seconds, 2)} s\n`;
    } else if (e.t === "error") {
      $("job-events").textContent += `error: ${e.message}\n`;
    }
  };
  stream.addEventListener("end", (msg) => {
    const final = JSON.parse(msg.data);
    stream.close(); stream = null;
    redraw();
    if (progressText !== null) { $("job-progress").textContent = progressText; progressText = null; }
    $("job-progress").textContent += ` — ${final.state}`;
    refreshJobs();
    if (final.state === "failed" && final.error) showError({ message: final.error, field: final.error_field });
    if (final.output && final.state !== "failed") emit("results-changed", final.output[1]);
  });
  stream.onerror = () => { /* the browser reconnects by itself; the job goes on */ };
}

// refreshes overlap (a timer, submits, cancels) and their answers may arrive out of order on
// a busy machine: an older answer must never replace a newer list (a Cancel button would
// then sit where another job's row now is)
let refreshAsked = 0, refreshShown = 0;

export async function refreshJobs() {
  const mine = ++refreshAsked;
  let data;
  try { data = await api("/api/jobs"); } catch (e) { return; }
  if (mine < refreshShown) return;
  refreshShown = mine;
  state.jobs = data.jobs;
  const rows = data.jobs.filter((j) => j.kind === "optimize").slice(0, 20).map((j) => {
    const step = j.last_step;
    const beat = j.last_progress;
    const progress = beat ? `it ${beat.i} under way: ${beat.text}`
      : step ? `it ${step.i}, ${fmt(step.psnr, 2)} dB` : (j.stage || "");
    const actions = [];
    if (j.state === "queued" || j.state === "running")
      actions.push(el("button", { type: "button", class: "cancel", "data-job": j.id, text: "Cancel", onclick: () => cancel(j.id) }));
    actions.push(el("button", { type: "button", text: "Watch", onclick: () => watch(j) }));
    actions.push(el("a", { href: `/api/jobs/${j.id}/log`, target: "_blank", text: "log", title: "the job's console output" }));
    if (j.output && (j.state === "done" || (j.state === "cancelled" && j.last_step)))
      actions.push(el("button", { type: "button", text: "Open", onclick: () => { showTab("result"); emit("open-result", j.output[1]); } }));
    return el("tr", { class: j.id === watched ? "selected" : "", "data-job": j.id, "data-state": j.state },
      el("td", { text: j.output ? j.output[1] : j.title }),
      el("td", { class: `state-${j.state}`, text: j.state }),
      el("td", { text: progress, title: j.error || "" }),
      el("td", {}, actions));
  });
  $("job-list").replaceChildren(el("tr", {}, el("th", { text: "result" }), el("th", { text: "state" }), el("th", { text: "progress" }), el("th")), ...rows);
}

async function cancel(id) {
  try { await api(`/api/jobs/${id}/cancel`, { method: "POST", body: {} }); } catch (e) { showError(e); }
  refreshJobs();
}

async function run() {
  clearErrors();
  const options = collectOptions();
  if (!options.input) { showError({ message: "choose an input on the Scene tab first", field: "input" }); return; }
  const body = { options };
  const name = $("result-name").value.trim();
  if (name) body.name = name;
  try {
    const job = await api("/api/jobs/optimize", { body });
    status(`submitted: ${job.title}`);
    await refreshJobs();
    watch(job);
  } catch (e) { showError(e, "result-name"); }
}

on("meta", (meta) => {
  $("solver-select").replaceChildren(el("option", { value: "", text: "default (sart)" }), ...meta.solvers.map((s) => el("option", { value: s, text: s })));
});
on("tab", (name) => { if (name === "optimise") { refreshJobs(); if (chart) chart.setSize({ width: $("psnr-chart").clientWidth, height: 320 }); } });
$("run-job").addEventListener("click", run);
// for tests and the console: how many points the live chart holds, and of which job
window.layered3dWorkbench = {
  chartPoints: () => points.s.length + (latest ? 1 : 0),
  chartStride: () => stride,
  // the iterations, seconds and PSNR the chart holds, the latest last
  chartData: () => [[...points.i, ...(latest ? [latest.i] : [])],
                    [...points.s, ...(latest ? [latest.s] : [])],
                    [...points.psnr, ...(latest ? [latest.psnr] : [])]],
  // a step event as the job's stream delivers it (the console: try the chart on a long run)
  chartFeed: (e) => { addPoint(e); scheduleRedraw(); },
  watched: () => watched,
};
setInterval(() => { if (document.querySelector("#tab-optimise.active")) refreshJobs(); }, 2000);
refreshJobs();
