// The operator page: live frames over /api/ws, annotated video over MJPEG, controls over REST.

import { api, getToken, setToken } from "./api.js";
import { ParamsPanel } from "./params.js";
import { drawGauge, drawHeatmap, drawHistogram, drawTimings, TIMING_SERIES } from "./plots.js";

const STALE_AFTER_MS = 1000;     // no frame for this long: the steering must not be trusted
const SOURCE_POLL_MS = 1000;
const HISTORY_FRAMES = 150;      // about 5 s at 30 fps in the timing plot
const FPS_WINDOW_FRAMES = 30;
const RECONNECT_MAX_MS = 5000;
// The bundled clips (sample_videos/); the API has no list of them yet, and any other name still works.

const $ = (id) => document.getElementById(id);
const fmt = (value, digits, sign = false) =>
  value == null ? "–" : `${sign && value > 0 ? "+" : ""}${Number(value).toFixed(digits)}`;

const view = {
  socket: null,
  socketOpen: false,
  reconnectMs: 500,
  lastMessageAt: performance.now(),
  latest: null,
  drawPending: false,
  history: [],
  source: null,
  refreshingParams: false,
  recording: null,
};

function showError(id, err) {
  const node = $(id);
  node.textContent = err ? err.message || String(err) : "";
  node.hidden = !err;
}

// --- live frames -------------------------------------------------------------------------------

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const socket = new WebSocket(`${scheme}://${location.host}/api/ws?arrays=1`);
  view.socket = socket;
  socket.onopen = () => {
    view.socketOpen = true;
    view.reconnectMs = 500;
    restartVideo();
    loadEverything();
  };
  socket.onmessage = (event) => onFrame(JSON.parse(event.data));
  socket.onclose = () => {
    view.socketOpen = false;
    updateStatus();
    setTimeout(connect, view.reconnectMs);
    view.reconnectMs = Math.min(view.reconnectMs * 2, RECONNECT_MAX_MS);
  };
}

function restartVideo() {
  // A fresh URL, because the old multipart response died with the server or the network.
  $("video").src = `/api/stream.mjpg?t=${Date.now()}`;
}

function onFrame(frame) {
  view.lastMessageAt = performance.now();
  view.latest = frame;
  view.history.push(frame);
  if (view.history.length > HISTORY_FRAMES) view.history.shift();
  if (frame.params_version != null && frame.params_version !== params.version && !view.refreshingParams) {
    // Someone else (viser, REST, a preset, the lighting call) changed the params.
    view.refreshingParams = true;
    params.refresh().catch(() => {}).finally(() => { view.refreshingParams = false; });
  }
  if (!view.drawPending) {
    // Draw at most once per screen refresh; a burst of messages draws only the newest.
    view.drawPending = true;
    requestAnimationFrame(draw);
  }
}

function fps() {
  // From frame indices and capture times, so messages skipped by a slow page do not lower it.
  const recent = view.history.slice(-FPS_WINDOW_FRAMES);
  if (recent.length < 2) return null;
  const first = recent[0], last = recent[recent.length - 1];
  const spanS = last.captured_at - first.captured_at;
  return spanS > 0 ? (last.frame_index - first.frame_index) / spanS : null;
}

function draw() {
  view.drawPending = false;
  const f = view.latest;
  $("frame-index").textContent = f.frame_index ?? "–";
  $("fps").textContent = fmt(fps(), 1);
  $("steer-offset").textContent = fmt(f.steering_offset, 2, true);
  $("steer-angle").textContent = f.angle_deg == null ? "–" : `${fmt(f.angle_deg, 1, true)}°`;
  $("steer-x").textContent = f.steering_x_px == null ? "–" : `${fmt(f.steering_x_px, 0)} px`;
  drawGauge($("gauge"), f.steering_offset, f.angle_deg, f.reliable && !isStale());
  $("votes").textContent = `${f.votes ?? "–"} / ${f.total_points ?? "–"}`;
  $("vote-fraction").textContent = fmt(f.vote_fraction, 2);
  $("peak-margin").textContent = fmt(f.peak_margin, 2);
  $("rows-used").textContent = f.rows_used ?? "–";
  $("rows-bypassed").textContent = f.rows_bypassed ?? "–";
  $("polarity-used").textContent = f.polarity_used ?? "–";
  const peak = drawHeatmap($("heatmap"), f.accumulator, f.slopes_deg, f.intercepts_px);
  $("peak-label").textContent = peak
    ? `peak (ring): ${fmt(peak.angleDeg, 1, true)}° at ${fmt(peak.interceptPx, 0)} px, ${peak.votes} votes`
      + (f.found ? ` · fitted line ${fmt(f.angle_deg, 1, true)}° at ${fmt(f.intercept_px, 0)} px` : " · no line")
    : "The server does not send the accumulator yet (the WebSocket message lacks it).";
  drawHistogram($("histogram"), f.histogram, f.threshold);
  drawTimings($("timings"), view.history);
  $("timing-legend").replaceChildren(...TIMING_SERIES.map((s) => {
    const span = document.createElement("span");
    span.style.color = s.color;
    span.textContent = `${s.key} ${fmt(f.timings_ms?.[s.key], 1)} ms`;
    return span;
  }));
  updateStatus();
}

function isStale() {
  return !view.socketOpen || performance.now() - view.lastMessageAt > STALE_AFTER_MS;
}

// The banner, the link pill and the reliability light: what the operator may trust right now.
function updateStatus() {
  const stale = isStale();
  const ageS = ((performance.now() - view.lastMessageAt) / 1000).toFixed(1);
  const source = view.source;
  let text = null, info = false;
  if (!view.socketOpen) {
    text = `SERVER GONE: no connection to the detector; reconnecting… (last frame ${ageS} s ago)`;
  } else if (stale && source?.state === "paused") {
    text = `Source paused at frame ${source.position ?? "–"}: steering is not updating.`;
    info = true;
  } else if (stale) {
    text = `STALE: no new frame for ${ageS} s. Source ${source?.state ?? "unknown"}`
      + (source?.message ? `: ${source.message}` : ".");
  }
  const banner = $("banner");
  banner.hidden = !text;
  banner.textContent = text || "";
  banner.classList.toggle("info", info);
  document.querySelector(".video").classList.toggle("stale", stale);

  const pill = $("link-state");
  pill.textContent = !view.socketOpen ? "offline" : stale ? "stale" : "live";
  pill.className = `pill ${!view.socketOpen || stale ? "pill-bad" : "pill-good"}`;

  const f = view.latest;
  const light = $("reliable-light");
  const [label, kind] = !f ? ["NO DATA", "bad"] : stale ? ["STALE", "bad"] : !f.found ? ["NO LINE", "bad"]
    : f.reliable ? ["RELIABLE", "good"] : ["UNRELIABLE", "warn"];
  light.textContent = label;
  light.className = `light light-${kind}`;
}

// --- source, recordings, presets, lighting ----------------------------------------------------

async function pollSource() {
  try {
    showSource(await api("GET", "/source"));
  } catch {
    // The WebSocket close already reports a dead server; nothing more to show here.
  }
}

function showSource(source) {
  view.source = source;
  const state = $("source-state");
  state.textContent = source.state;
  state.className = `pill ${{ playing: "pill-good", paused: "pill-warn" }[source.state] || "pill-bad"}`;
  const position = source.frame_count ? `frame ${source.position ?? "–"} of ${source.frame_count}` : "";
  $("source-detail").textContent = [source.spec, source.kind, position, source.message].filter(Boolean).join(" · ");
  $("pause").textContent = source.state === "paused" ? "Resume" : "Pause";
  updateStatus();
}

async function sourceAction(action) {
  try {
    showSource(await api("POST", "/source/control", { action }));
    showError("source-error", null);
  } catch (err) {
    showError("source-error", err);
  }
}

async function loadRecordings() {
  const list = await api("GET", "/recordings");
  view.recording = list.active;
  const button = $("rec-toggle");
  button.textContent = list.active ? `Stop recording ${list.active.id}` : "Start recording";
  button.classList.toggle("recording", Boolean(list.active));
  showError("rec-error", list.last_error ? new Error(list.last_error) : null);
  $("rec-list").replaceChildren(...list.recordings.map((rec) => {
    const item = document.createElement("li");
    const size = rec.bytes == null ? "" : `${(rec.bytes / 2 ** 20).toFixed(1)} MB`;
    item.append(`${rec.id}${rec.active ? " (recording)" : ""} · ${rec.frames} frames · ${size}`);
    const link = document.createElement("a");
    link.href = `/api/recordings/${encodeURIComponent(rec.id)}`;
    link.download = `${rec.id}.rrd`;
    link.textContent = "download";
    item.append(link);
    return item;
  }));
}

async function loadPresets(selected) {
  const { presets } = await api("GET", "/presets");
  const select = $("preset-select");
  const keep = selected ?? select.value;
  select.replaceChildren(...presets.map((p) => {
    const option = new Option(p.builtin ? `${p.name} (built in)` : p.name, p.name);
    option.dataset.builtin = p.builtin;
    return option;
  }));
  if (presets.some((p) => p.name === keep)) select.value = keep;
  onPresetSelected();
}

function onPresetSelected() {
  const option = $("preset-select").selectedOptions[0];
  $("preset-delete").disabled = !option || option.dataset.builtin === "true";
}

async function applyPreset(name) {
  try {
    const state = await api("POST", `/presets/${encodeURIComponent(name)}/apply`);
    params.clearErrors();
    params.apply(state);
    showError("preset-error", null);
  } catch (err) {
    showError("preset-error", err);
  }
}

function onParamsState(state) {
  $("params-version").textContent = state.version;
  const entries = Object.entries(state.changed || {});
  // A preset or the startup changes everything: name the fields only when there are a few.
  const changed = entries.length > 3 ? `${entries.length} fields` : entries.map(([k, v]) => `${k}=${v}`).join(", ");
  $("params-origin").textContent = `v${state.version} · last change by ${state.source}${changed ? `: ${changed}` : ""}`;
  const mode = { dark: "natural", bright: "artificial" }[state.params.polarity];
  for (const radio of document.querySelectorAll("input[name=lighting]")) radio.checked = radio.value === mode;
}

async function loadLinks() {
  const urls = await api("GET", "/ui");
  for (const [id, url, missing] of [["link-viser", urls.viser_url, "viser panel not running"],
    ["link-rerun", urls.rerun_web_url, "Rerun web viewer off"]]) {
    const link = $(id);
    if (url) link.href = url; else link.removeAttribute("href");
    link.title = url || missing;
  }
}

async function loadEverything() {
  await Promise.allSettled([params.refresh(), loadPresets(), loadLinks(), loadRecordings(), pollSource()]);
}

async function detectUpload(file) {
  const out = $("detect-result");
  out.classList.remove("error");
  out.textContent = `Detecting in ${file.name}…`;
  try {
    const d = await api("POST", "/detect", file);
    out.textContent = [
      `${file.name}: ${d.image_shape[1]}×${d.image_shape[0]} px`,
      d.found ? `line found, ${d.reliable ? "reliable" : "NOT reliable"}` : "no line found",
      `offset ${fmt(d.steering_offset, 2, true)} · angle ${fmt(d.angle_deg, 1, true)}° · x ${fmt(d.steering_x_px, 0)} px`,
      `votes ${d.votes} / ${d.total_points} · threshold ${fmt(d.threshold, 0)} · polarity ${d.polarity_used}`,
    ].join("\n");
  } catch (err) {
    out.classList.add("error");
    out.textContent = `${file.name}: ${err.message}`;
  }
}

// --- wiring -----------------------------------------------------------------------------------

const params = new ParamsPanel($("params"), onParamsState);

function wire() {
  $("token").value = getToken();
  $("token").addEventListener("change", () => { setToken($("token").value.trim()); loadEverything(); });
  api("GET", "/source/samples").then(({ samples }) => $("sample-clips").replaceChildren(
    ...samples.map((s) => new Option(s.description, s.source)))).catch(() => {});
  $("source-upload").addEventListener("change", async (event) => {
    const [file] = event.target.files;
    if (!file) return;
    try {
      showSource(await api("POST", "/source/upload", file));
      showError("source-error", null);
    } catch (err) {
      showError("source-error", err);
    }
  });
  $("source-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    try {
      showSource(await api("PUT", "/source", { source: $("source-input").value.trim() }));
      showError("source-error", null);
    } catch (err) {
      showError("source-error", err);
    }
  });
  $("pause").addEventListener("click", () => sourceAction(view.source?.state === "paused" ? "resume" : "pause"));
  $("step").addEventListener("click", () => sourceAction("step"));
  $("upload").addEventListener("change", (event) => {
    const [file] = event.target.files;
    if (file) detectUpload(file);
  });
  $("rec-form").addEventListener("submit", async (event) => {
    event.preventDefault();
    const name = $("rec-name").value.trim();
    const body = view.recording ? { action: "stop" } : { action: "start", ...(name ? { name } : {}) };
    try {
      await api("POST", "/recordings", body);
      showError("rec-error", null);
      await loadRecordings();
    } catch (err) {
      showError("rec-error", err);
    }
  });
  $("preset-select").addEventListener("change", onPresetSelected);
  $("preset-apply").addEventListener("click", () => applyPreset($("preset-select").value));
  $("reset-paper").addEventListener("click", () => applyPreset("paper"));
  $("reset-default").addEventListener("click", () => applyPreset("default"));
  $("preset-delete").addEventListener("click", async () => {
    try {
      await api("DELETE", `/presets/${encodeURIComponent($("preset-select").value)}`);
      showError("preset-error", null);
      await loadPresets();
    } catch (err) {
      showError("preset-error", err);
    }
  });
  $("preset-save").addEventListener("submit", async (event) => {
    event.preventDefault();
    const name = $("preset-name").value.trim();
    try {
      await api("PUT", `/presets/${encodeURIComponent(name)}`);
      showError("preset-error", null);
      await loadPresets(name);
    } catch (err) {
      showError("preset-error", err);
    }
  });
  for (const radio of document.querySelectorAll("input[name=lighting]")) {
    radio.addEventListener("change", async () => {
      try {
        await api("PUT", "/lighting", { mode: radio.value });
        await params.refresh();
        showError("lighting-error", null);
      } catch (err) {
        showError("lighting-error", err);
      }
    });
  }
}

// Until the server answers, keep retrying: the page may be opened before the service is up.
async function start() {
  try {
    await params.build();
  } catch (err) {
    const banner = $("banner");
    banner.hidden = false;
    banner.textContent = `SERVER GONE: cannot load the detector's parameters (${err.message}); retrying…`;
    setTimeout(start, RECONNECT_MAX_MS / 2);
    return;
  }
  connect();
  setInterval(pollSource, SOURCE_POLL_MS);
  setInterval(() => { if (view.recording) loadRecordings().catch(() => {}); }, SOURCE_POLL_MS);
  setInterval(updateStatus, STALE_AFTER_MS / 4);
}

wire();
start();
