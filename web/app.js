// The operator page: live frames over /api/ws, annotated video over MJPEG, controls over REST.

import { api, getToken, setToken } from "./api.js";
import { ParamsPanel } from "./params.js";
import { drawGauge, drawHeatmap, drawHistogram, drawOverlay, drawTimings, TIMING_SERIES } from "./plots.js";
import { SimMap } from "./simmap.js";

// No frame for this long: the steering must not be trusted. The server's --stale-after-ms, from
// GET /api/ui (until it answers, the server's default).
let staleAfterMs = 500;
const SOURCE_POLL_MS = 1000;
const REVIEWS_POLL_MS = 10000;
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
  calibration: null,   // the POST /api/calibrate answer on show, until confirmed or discarded
};
// Fields the calibration proposes, in the order the proposal table lists them.
const CALIBRATED = ["polarity", "width_min_px", "width_max_px", "background_window_px", "contrast_min_gray",
  "angle_max_deg", "threshold_mode"];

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
  $("steer-cross").textContent = f.cross_track_px == null ? "–" : `${fmt(f.cross_track_px, 0, true)} px`;
  $("track-state").textContent = f.state ?? "–";
  $("track-confidence").textContent = fmt(f.confidence, 2);
  $("track-offset").textContent = fmt(f.tracked_steering_offset, 2, true);
  $("track-angle").textContent = f.tracked_angle_deg == null ? "–" : `${fmt(f.tracked_angle_deg, 1, true)}°`;
  $("track-cross").textContent = f.tracked_cross_track_px == null ? "–" : `${fmt(f.tracked_cross_track_px, 0, true)} px`;
  if (f.frame_shape) params.setFrameShape(f.frame_shape);
  drawGauge($("gauge"), f.steering_offset, f.angle_deg, f.reliable && !isStale());
  $("votes").textContent = `${f.votes ?? "–"} / ${f.total_points ?? "–"}`;
  $("vote-fraction").textContent = fmt(f.vote_fraction, 2);
  $("peak-margin").textContent = fmt(f.peak_margin, 2);
  $("rows-used").textContent = f.rows_used ?? "–";
  $("rows-bypassed").textContent = f.rows_bypassed ?? "–";
  $("polarity-used").textContent = f.polarity_used ?? "–";
  showReliability(f);
  const peak = drawHeatmap($("heatmap"), f.accumulator, f.angles_deg, f.offsets_px);
  $("peak-label").textContent = peak
    ? `peak (ring): ${fmt(peak.angleDeg, 1, true)}° at ${fmt(peak.offsetPx, 0, true)} px, ${peak.votes} votes`
      + (f.found ? ` · fitted line ${fmt(f.angle_deg, 1, true)}° at ${fmt(f.cross_track_px, 0, true)} px` : " · no line")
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

// One test that decides `reliable` against its limit, "✓ votes 480 ≥ 12", as the Python views
// say it (app/sinks/reliability_text.py).
function checkText(check) {
  const mark = check.passed ? "✓" : "✗";
  const digits = check.name === "votes" ? 0 : 2;
  if (check.name === "angle_deg") {
    return `${mark} angle ${fmt(check.value, 1, true)}° ${check.passed ? "inside" : "outside"} ±${fmt(check.limit, 0)}°`;
  }
  return `${mark} ${check.name} ${fmt(check.value, digits)} ${check.passed ? "≥" : "<"} ${fmt(check.limit, digits)}`;
}

let shownChecks = "";
function showReliability(f) {
  $("unreliable-reason").textContent = f.unreliable_reason ?? "";
  const checks = f.reliability_checks ?? [];
  const key = JSON.stringify(checks.map(checkText));
  if (key === shownChecks) return;
  shownChecks = key;
  $("reliability-checks").replaceChildren(...checks.map((check) => {
    const item = document.createElement("li");
    item.className = check.passed ? "check-pass" : "check-fail";
    item.dataset.check = check.name;
    item.textContent = checkText(check);
    return item;
  }));
}

function isStale() {
  return !view.socketOpen || performance.now() - view.lastMessageAt > staleAfterMs;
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

const simMap = new SimMap($("sim-card"), $("sim-map"), $("sim-status"));

async function pollSource() {
  try {
    showSource(await api("GET", "/source"));
    await simMap.update(view.source, view.latest?.state === "tracking");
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
    item.append(`${rec.id}${rec.active ? " (recording)" : ""}${rec.review ? ` (review ${rec.review})` : ""} · ` +
      `${rec.frames} frames · ${size}`);
    const link = document.createElement("a");
    link.href = `/api/recordings/${encodeURIComponent(rec.id)}`;
    link.download = `${rec.id}.rrd`;
    link.textContent = "download";
    item.append(link);
    return item;
  }));
}

async function loadReviews() {
  const list = await api("GET", "/reviews");
  $("reviews-folder").textContent = list.folder;
  $("review-list").replaceChildren(...list.reviews.map((run) => {
    const item = document.createElement("li");
    const written = new Date(run.written_at * 1000).toLocaleString();
    item.append(`${run.id} · ${run.videos} videos${run.failed ? `, ${run.failed} failed` : ""} · ${written} `);
    const link = document.createElement("a");
    link.href = run.report_url;
    link.target = "_blank";
    link.rel = "noopener";
    link.textContent = "open report";
    item.append(link);
    return item;
  }));
}

// The preset the live params came from, and whether they were edited since: the menu names it
// ("default (live, modified)") and shows it selected whenever that changes.
const livePreset = { name: null, modified: false };

function presetLabel(option) {
  const live = option.value === livePreset.name;
  const notes = [option.dataset.builtin === "true" ? "built in" : null,
    live ? (livePreset.modified ? "live, modified" : "live") : null].filter(Boolean);
  return notes.length ? `${option.value} (${notes.join(", ")})` : option.value;
}

function showLivePreset(state) {
  const changed = state.preset !== livePreset.name || state.preset_modified !== livePreset.modified;
  livePreset.name = state.preset ?? null;
  livePreset.modified = Boolean(state.preset_modified);
  const select = $("preset-select");
  for (const option of select.options) option.textContent = presetLabel(option);
  if (changed && [...select.options].some((o) => o.value === livePreset.name)) {
    select.value = livePreset.name;
    onPresetSelected();
  }
  $("preset-live").textContent = livePreset.name == null ? "live params: no preset loaded"
    : `live params: ${livePreset.name}${livePreset.modified ? " (modified)" : ""}`;
}

async function loadPresets(selected) {
  const { presets } = await api("GET", "/presets");
  const select = $("preset-select");
  const keep = selected ?? (select.value || livePreset.name);
  select.replaceChildren(...presets.map((p) => {
    const option = new Option(p.name, p.name);
    option.dataset.builtin = p.builtin;
    option.textContent = presetLabel(option);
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
  showLivePreset(state);
  const entries = Object.entries(state.changed || {});
  // A preset or the startup changes everything: name the fields only when there are a few.
  const changed = entries.length > 3 ? `${entries.length} fields` : entries.map(([k, v]) => `${k}=${v}`).join(", ");
  $("params-origin").textContent = `v${state.version} · last change by ${state.source}${changed ? `: ${changed}` : ""}`;
  const mode = { dark: "natural", bright: "artificial" }[state.params.polarity];
  for (const radio of document.querySelectorAll("input[name=lighting]")) radio.checked = radio.value === mode;
}

async function loadLinks() {
  const urls = await api("GET", "/ui");
  staleAfterMs = urls.stale_after_ms;
  $("link-state").title = `stale after ${staleAfterMs} ms without a frame (the server's --stale-after-ms)`;
  for (const [id, url, missing] of [["link-viser", urls.viser_url, "viser panel not running"],
    ["link-rerun", urls.rerun_web_url, "Rerun web viewer off"]]) {
    const link = $(id);
    if (url) link.href = url; else link.removeAttribute("href");
    link.title = url || missing;
  }
}

async function loadEverything() {
  await Promise.allSettled([params.refresh(), loadPresets(), loadLinks(), loadRecordings(), loadReviews(),
    pollSource()]);
}

async function detectUpload(file) {
  const out = $("detect-result");
  out.classList.remove("error");
  out.textContent = `Detecting in ${file.name}…`;
  const picture = $("detect-image");
  picture.hidden = true;
  try {
    const d = await api("POST", "/detect?annotated=true", file);
    out.textContent = [
      `${file.name}: ${d.image_shape[1]}×${d.image_shape[0]} px`,
      d.found ? `line found, ${d.reliable ? "reliable" : "NOT reliable"}` : "no line found",
      ...(d.unreliable_reason ? [d.unreliable_reason] : []),
      `offset ${fmt(d.steering_offset, 2, true)} · angle ${fmt(d.angle_deg, 1, true)}° · x ${fmt(d.steering_x_px, 0)} px`
        + ` · cross-track ${fmt(d.cross_track_px, 0, true)} px`,
      `votes ${d.votes} / ${d.total_points} · threshold ${fmt(d.threshold, 0)} · polarity ${d.polarity_used}`,
      ...(d.reliability_checks ?? []).map(checkText),
    ].join("\n");
    if (d.annotated_jpeg_base64) {
      picture.src = `data:image/jpeg;base64,${d.annotated_jpeg_base64}`;
      picture.alt = `${file.name} with its features, line and steering drawn as on the live frame`;
      picture.hidden = false;
    }
  } catch (err) {
    out.classList.add("error");
    out.textContent = `${file.name}: ${err.message}`;
  }
}

// --- click to calibrate -----------------------------------------------------------------------

// The input-frame px under a click on the displayed image (object-fit: contain letterboxes it), or
// null outside the picture. The server scales wide frames down for the stream (preview_width_px), so
// the picture's own px are scaled back to the frame's, from the newest message's frame_shape.
function framePosition(event) {
  const image = $("video");
  const [cols, rows] = [image.naturalWidth, image.naturalHeight];
  if (!cols || !rows) return null;
  const box = image.getBoundingClientRect();
  const scale = Math.min(box.width / cols, box.height / rows);
  const x = (event.clientX - box.left - (box.width - cols * scale) / 2) / scale;
  const y = (event.clientY - box.top - (box.height - rows * scale) / 2) / scale;
  if (!(x >= 0 && y >= 0 && x < cols && y < rows)) return null;
  const [frameRows, frameCols] = view.latest?.frame_shape ?? [rows, cols];
  return { x: x * frameCols / cols, y: y * frameRows / rows };
}

// "12 px (≈ 36 input px)": a px-valued param in processing px, with its meaning in the input frame.
function pxWithInput(name, value, proposal) {
  const scale = proposal.measured.processing_scale;
  return name.endsWith("_px") && scale !== 1 ? `${value} px (≈ ${Math.round(value / scale)} input px)` : `${value}`;
}

function showCalibration(proposal) {
  view.calibration = proposal;
  drawOverlay($("overlay"), proposal);
  const busy = proposal === null;
  $("calibrate-confirm").disabled = busy;
  $("calibrate-cancel").disabled = busy;
  $("calibrate-table").hidden = busy;
  $("calibrate-explanation").hidden = busy;
  if (busy) return;
  const m = proposal.measured;
  const p = proposal.preview;
  $("calibrate-status").textContent = `Frame ${proposal.frame_index}: ${m.polarity} target at ${fmt(m.angle_deg, 1, true)}°, `
    + `${fmt(m.width_input_px[0], 0)}–${fmt(m.width_input_px[1], 0)} input px wide `
    + `(${fmt(m.width_processing_px[0], 0)}–${fmt(m.width_processing_px[1], 0)} processing px), `
    + `contrast ${fmt(m.contrast_gray, 0)}. Preview: `
    + (p.found ? `line ${p.reliable ? "reliable" : "NOT reliable"}` : "no line")
    + (proposal.current.reliable ? " (the live params were reliable on this frame too)." : " (the live params were not).");
  $("calibrate-table").tBodies[0].replaceChildren(...CALIBRATED.map((name) => {
    const row = document.createElement("tr");
    const changed = name in proposal.changes;
    row.className = changed ? "changed" : "";
    row.dataset.calibrated = name;
    for (const text of [name, pxWithInput(name, params.value(name), proposal),
      pxWithInput(name, proposal.params[name], proposal)]) {
      const cell = document.createElement("td");
      cell.textContent = text;
      row.append(cell);
    }
    return row;
  }));
  $("calibrate-explanation").textContent = proposal.explanation;
}

async function calibrateAt(position) {
  showError("calibrate-error", null);
  $("calibrate-status").textContent = `Measuring the target at (${position.x.toFixed(0)}, ${position.y.toFixed(0)})…`;
  try {
    showCalibration(await api("POST", "/calibrate", { x: position.x, y: position.y }));
  } catch (err) {
    showCalibration(null);
    $("calibrate-status").textContent = "No proposal.";
    showError("calibrate-error", err);
  }
}

// Confirming is an ordinary params change (PATCH /api/params): validated, versioned, echoed to every UI.
async function confirmCalibration() {
  const proposal = view.calibration;
  if (!proposal) return;
  try {
    const state = await api("PATCH", "/params?source=ui", proposal.changes);
    params.clearErrors();
    params.apply(state);
    showCalibration(null);
    $("calibrate-status").textContent = `Applied as params v${state.version}: `
      + (Object.entries(proposal.changes).map(([k, v]) => `${k}=${v}`).join(", ") || "no change was needed");
  } catch (err) {
    showError("calibrate-error", err);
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
    const source = $("source-input").value.trim();
    try {
      showSource(await api("PUT", "/source", { source }));
      showError("source-error", null);
    } catch (err) {
      // 403: a path outside the folders a network client may play from. The server words it for
      // API clients; here the way in is the page's own upload control.
      showError("source-error", err.status === 403
        ? `${source} is outside the folders this server may play from: choose the file under `
          + `"play a video file" just below and the page uploads it (or start the server with --source).`
        : err);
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
  $("overlay").addEventListener("click", (event) => {
    const position = framePosition(event);
    if (position) calibrateAt(position);
  });
  $("calibrate-confirm").addEventListener("click", confirmCalibration);
  $("calibrate-cancel").addEventListener("click", () => {
    showCalibration(null);
    $("calibrate-status").textContent = "Discarded; the params are unchanged.";
  });
  window.addEventListener("resize", () => drawOverlay($("overlay"), view.calibration));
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
  // A review finishes outside the app: look for new reports and their recordings now and then.
  setInterval(() => { loadReviews().catch(() => {}); loadRecordings().catch(() => {}); }, REVIEWS_POLL_MS);
  setInterval(updateStatus, 100);  // the stale light within 0.1 s of the limit
}

wire();
start();
