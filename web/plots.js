// Canvas drawings of the side panels: accumulator heatmap, histogram, steering gauge, timings.

const FONT = "13px system-ui, sans-serif";
const AXIS = "#c8d0da";
const GRID = "#2c3440";
const THRESHOLD = "#ff5c5c";
const PREVIEW = "#00e5ff";

// Size the backing store to the element's CSS size, so text stays sharp on any screen.
function fit(canvas) {
  const ratio = window.devicePixelRatio || 1;
  const width = canvas.clientWidth;
  const height = canvas.clientHeight;
  if (canvas.width !== Math.round(width * ratio) || canvas.height !== Math.round(height * ratio)) {
    canvas.width = Math.round(width * ratio);
    canvas.height = Math.round(height * ratio);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
  ctx.clearRect(0, 0, width, height);
  ctx.font = FONT;
  return { ctx, width, height };
}

function message(canvas, text) {
  const { ctx, width, height } = fit(canvas);
  ctx.fillStyle = AXIS;
  ctx.textAlign = "center";
  ctx.textBaseline = "middle";
  ctx.fillText(text, width / 2, height / 2);
}

// Viridis, sampled at 9 stops and interpolated: perceptually even and readable for colour-blind users.
const VIRIDIS_STOPS = [
  [68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
  [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37],
];
const VIRIDIS = Array.from({ length: 256 }, (_, i) => {
  const x = (i / 255) * (VIRIDIS_STOPS.length - 1);
  const k = Math.min(Math.floor(x), VIRIDIS_STOPS.length - 2);
  const t = x - k;
  return VIRIDIS_STOPS[k].map((v, c) => Math.round(v + t * (VIRIDIS_STOPS[k + 1][c] - v)));
});

// Round steps (1, 2, 5 x 10^n) giving about `count` ticks over [lo, hi].
function ticks(lo, hi, count) {
  const raw = (hi - lo) / count;
  const power = 10 ** Math.floor(Math.log10(raw));
  // The round step nearest the raw one, so the count stays close to what was asked.
  const step = [1, 2, 5, 10].map((m) => m * power).reduce((a, b) => (Math.abs(Math.log(b / raw)) < Math.abs(Math.log(a / raw)) ? b : a));
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) out.push(+v.toFixed(6));
  return out;
}

// The smallest 1, 2 or 5 x 10^n at or above v.
function roundUp(v) {
  const power = 10 ** Math.floor(Math.log10(v));
  return [1, 2, 5, 10].map((m) => m * power).find((s) => s >= v);
}

// accumulator: n_angles rows of n_offsets vote counts over the whole line space; anglesDeg (ascending,
// degrees from vertical in (-90, 90]) and offsetsPx (signed cross-track offset from the frame centre,
// input px) are its axes.
export function drawHeatmap(canvas, accumulator, anglesDeg, offsetsPx) {
  if (!accumulator || !accumulator.length) {
    message(canvas, "not sent by the server yet");
    return null;
  }
  const { ctx, width, height } = fit(canvas);
  const rows = accumulator.length;
  const cols = accumulator[0].length;
  let peak = 0, peakRow = 0, peakCol = 0;
  for (let i = 0; i < rows; i++) {
    for (let j = 0; j < cols; j++) {
      if (accumulator[i][j] > peak) [peak, peakRow, peakCol] = [accumulator[i][j], i, j];
    }
  }
  // Colour follows the square root of the votes: linear, the peak would be the only bright cell,
  // and the rival lines the operator needs to see against it would all look like zero.
  const level = (votes) => (peak ? Math.round(255 * Math.sqrt(votes / peak)) : 0);
  const image = new ImageData(cols, rows);
  for (let i = 0; i < rows; i++) {
    for (let j = 0; j < cols; j++) {
      const [r, g, b] = VIRIDIS[level(accumulator[i][j])];
      const o = (i * cols + j) * 4;
      image.data.set([r, g, b, 255], o);
    }
  }
  const cells = new OffscreenCanvas(cols, rows);
  cells.getContext("2d").putImageData(image, 0, 0);

  const left = 62, right = 56, top = 8, bottom = 34;
  const plotW = width - left - right, plotH = height - top - bottom;
  ctx.imageSmoothingEnabled = false;
  ctx.drawImage(cells, left, top, plotW, plotH);

  // Axes: cell centres are evenly spaced, so value -> position is linear between the end cells.
  const yOf = (deg) => top + ((deg - anglesDeg[0]) / (anglesDeg[rows - 1] - anglesDeg[0] || 1) * (rows - 1) + 0.5) * plotH / rows;
  const xOf = (px) => left + ((px - offsetsPx[0]) / (offsetsPx[cols - 1] - offsetsPx[0] || 1) * (cols - 1) + 0.5) * plotW / cols;
  ctx.fillStyle = AXIS;
  ctx.strokeStyle = AXIS;
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (const deg of ticks(anglesDeg[0], anglesDeg[rows - 1], 4)) {
    ctx.fillText(`${deg > 0 ? "+" : ""}${deg}°`, left - 6, yOf(deg));
    ctx.fillRect(left - 4, Math.round(yOf(deg)), 4, 1);
  }
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (const px of ticks(offsetsPx[0], offsetsPx[cols - 1], 5)) {
    ctx.fillText(`${px}`, xOf(px), top + plotH + 4);
    ctx.fillRect(Math.round(xOf(px)), top + plotH, 1, 4);
  }
  ctx.fillText("cross-track offset from the frame centre, px", left + plotW / 2, top + plotH + 19);
  ctx.save();
  ctx.translate(12, top + plotH / 2);
  ctx.rotate(-Math.PI / 2);
  ctx.fillText("angle from vertical", 0, -6);
  ctx.restore();

  // Colour bar in votes, on the same square-root scale: 0 at the bottom, the peak at the top.
  const barX = left + plotW + 8;
  for (let k = 0; k < plotH; k++) {
    const [r, g, b] = VIRIDIS[Math.round(255 * (1 - k / plotH))];
    ctx.fillStyle = `rgb(${r},${g},${b})`;
    ctx.fillRect(barX, top + k, 10, 1);
  }
  ctx.fillStyle = AXIS;
  ctx.textAlign = "left";
  for (const fraction of [1, 0.25, 0]) {
    ctx.textBaseline = fraction === 1 ? "top" : fraction === 0 ? "bottom" : "middle";
    ctx.fillText(`${Math.round(peak * fraction)}`, barX + 14, top + plotH * (1 - Math.sqrt(fraction)));
  }

  if (peak > 0) {
    const x = left + (peakCol + 0.5) * plotW / cols;
    const y = top + (peakRow + 0.5) * plotH / rows;
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#ff3df2";
    ctx.beginPath();
    ctx.arc(x, y, 9, 0, 2 * Math.PI);
    ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(x - 15, y); ctx.lineTo(x - 10, y);
    ctx.moveTo(x + 10, y); ctx.lineTo(x + 15, y);
    ctx.moveTo(x, y - 15); ctx.lineTo(x, y - 10);
    ctx.moveTo(x, y + 10); ctx.lineTo(x, y + 15);
    ctx.stroke();
  }
  return { votes: peak, angleDeg: anglesDeg[peakRow], offsetPx: offsetsPx[peakCol] };
}

export function drawHistogram(canvas, histogram, thresholdGray) {
  if (!histogram || !histogram.length) {
    message(canvas, "not sent by the server yet");
    return;
  }
  const { ctx, width, height } = fit(canvas);
  const left = 10, right = 10, top = 8, bottom = 34;
  const plotW = width - left - right, plotH = height - top - bottom;
  const peak = Math.max(...histogram) || 1;
  const xOf = (level) => left + (level / histogram.length) * plotW;
  ctx.fillStyle = "#8fa3b8";
  for (let level = 0; level < histogram.length; level++) {
    const h = (histogram[level] / peak) * plotH;
    ctx.fillRect(xOf(level), top + plotH - h, Math.max(plotW / histogram.length, 1), h);
  }
  ctx.fillStyle = AXIS;
  ctx.fillRect(left, top + plotH, plotW, 1);
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (const level of [0, 64, 128, 192, 255]) {
    ctx.fillText(`${level}`, xOf(level + 0.5), top + plotH + 4);
  }
  ctx.fillText("gray level", left + plotW / 2, top + plotH + 19);
  if (thresholdGray != null) {
    const x = xOf(thresholdGray + 0.5);
    ctx.fillStyle = THRESHOLD;
    ctx.fillRect(Math.round(x) - 1, top, 3, plotH);
    ctx.textAlign = x > width - 120 ? "right" : "left";
    ctx.textBaseline = "top";
    ctx.font = "bold 14px system-ui, sans-serif";
    ctx.fillText(`threshold ${thresholdGray.toFixed(0)}`, x + (ctx.textAlign === "left" ? 6 : -6), top + 2);
  }
}

// The offset as a needle on a -1..1 scale (negative = target left of centre), the line's angle
// as a tilted stroke through it; dimmed when the steering must not be used.
export function drawGauge(canvas, offset, angleDeg, usable) {
  const { ctx, width, height } = fit(canvas);
  const left = 16, right = 16, mid = height / 2 - 6;
  const span = width - left - right;
  const xOf = (v) => left + ((v + 1) / 2) * span;
  ctx.fillStyle = GRID;
  ctx.fillRect(left, mid - 3, span, 6);
  ctx.fillStyle = AXIS;
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  for (const v of [-1, -0.5, 0, 0.5, 1]) {
    ctx.fillRect(Math.round(xOf(v)), mid - (v === 0 ? 16 : 9), v === 0 ? 2 : 1, v === 0 ? 32 : 18);
    ctx.fillText(v === 0 ? "0" : `${v > 0 ? "+" : ""}${v}`, xOf(v), mid + 20);
  }
  ctx.textAlign = "left";
  ctx.fillText("◀ left", left, 2);
  ctx.textAlign = "right";
  ctx.fillText("right ▶", width - right, 2);
  if (offset == null) return;
  const x = xOf(Math.max(-1, Math.min(1, offset)));
  const tilt = ((angleDeg || 0) * Math.PI) / 180;
  const reach = 26;
  ctx.strokeStyle = usable ? "#ff3df2" : "#7a6a7a";
  ctx.lineWidth = 5;
  ctx.lineCap = "round";
  ctx.beginPath();
  // Row grows downwards and a positive angle puts the lower end further right.
  ctx.moveTo(x - reach * Math.sin(tilt), mid - reach * Math.cos(tilt));
  ctx.lineTo(x + reach * Math.sin(tilt), mid + reach * Math.cos(tilt));
  ctx.stroke();
}

export const TIMING_SERIES = [
  { key: "threshold", color: "#4fc3f7" },
  { key: "features", color: "#ffd54f" },
  { key: "hough", color: "#81c784" },
  { key: "total", color: "#ffffff" },
];

// history: [{timings_ms}] oldest first; one line per stage. The y range follows the typical
// frame (twice the 90th percentile), so one slow frame does not flatten the rest: taller
// spikes are clipped at the top edge and counted in the caption.
export function drawTimings(canvas, history) {
  const { ctx, width, height } = fit(canvas);
  const left = 40, right = 8, top = 8, bottom = 20;
  const plotW = width - left - right, plotH = height - top - bottom;
  const totals = history.map((h) => h.timings_ms?.total ?? 0).sort((a, b) => a - b);
  const typical = totals[Math.floor(0.9 * (totals.length - 1))] ?? 0;
  const yTop = roundUp(Math.max(1, 2 * typical));
  const clipped = totals.filter((v) => v > yTop).length;
  ctx.textAlign = "right";
  ctx.textBaseline = "middle";
  for (const v of ticks(0, yTop, 3)) {
    const y = top + plotH - (v / yTop) * plotH;
    ctx.fillStyle = GRID;
    ctx.fillRect(left, Math.round(y), plotW, 1);
    ctx.fillStyle = AXIS;
    ctx.fillText(`${v}`, left - 6, y);
  }
  ctx.textAlign = "center";
  ctx.textBaseline = "top";
  ctx.fillText(`ms per frame, last ${history.length} frames${clipped ? ` (${clipped} above ${yTop} ms clipped)` : ""}`,
    left + plotW / 2, top + plotH + 4);
  if (history.length < 2) return;
  ctx.lineWidth = 1.5;
  for (const series of TIMING_SERIES) {
    ctx.strokeStyle = series.color;
    ctx.beginPath();
    history.forEach((h, k) => {
      const x = left + (k / (history.length - 1)) * plotW;
      const y = top + plotH - (Math.min(h.timings_ms?.[series.key] ?? 0, yTop) / yTop) * plotH;
      if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y);
    });
    ctx.stroke();
  }
}

// Where the line at angleDeg from vertical, crossTrackPx from the frame centre, meets the frame's
// edges: [[col, row], [col, row]], or null when it misses the frame. Any orientation: the line is
// P = C + crossTrackPx * n + t * d with n = (cos a, -sin a) and d = (sin a, cos a) in (col, row).
export function lineInFrame(angleDeg, crossTrackPx, rows, cols) {
  const a = (angleDeg * Math.PI) / 180;
  const [nc, nr] = [Math.cos(a), -Math.sin(a)];
  const [dc, dr] = [Math.sin(a), Math.cos(a)];
  const [pc, pr] = [cols / 2 + crossTrackPx * nc, rows / 2 + crossTrackPx * nr];
  // Clip t to the frame box in each coordinate (Liang-Barsky).
  let lo = -Infinity, hi = Infinity;
  for (const [p, d, max] of [[pc, dc, cols], [pr, dr, rows]]) {
    if (Math.abs(d) < 1e-12) {
      if (p < 0 || p > max) return null;
      continue;
    }
    const [t0, t1] = [(0 - p) / d, (max - p) / d];
    lo = Math.max(lo, Math.min(t0, t1));
    hi = Math.min(hi, Math.max(t0, t1));
  }
  if (lo > hi) return null;
  return [[pc + lo * dc, pr + lo * dr], [pc + hi * dc, pr + hi * dr]];
}

// The calibration overlay on the live frame: the click, the measured target centre and the preview
// line with its ends, in the frame's own px mapped onto the displayed (object-fit: contain) image.
// calibration: the POST /api/calibrate response, or null to clear.
export function drawOverlay(canvas, calibration) {
  const { ctx, width, height } = fit(canvas);
  if (!calibration) return;
  const [rows, cols] = calibration.frame_shape;
  const scale = Math.min(width / cols, height / rows);
  const [ox, oy] = [(width - cols * scale) / 2, (height - rows * scale) / 2];
  const at = (c, r) => [ox + c * scale, oy + r * scale];
  const p = calibration.preview;
  ctx.lineWidth = 3;
  ctx.strokeStyle = PREVIEW;
  ctx.fillStyle = PREVIEW;
  if (p.found && p.angle_deg != null && p.cross_track_px != null) {
    const ends = lineInFrame(p.angle_deg, p.cross_track_px, rows, cols);
    if (ends) {
      ctx.setLineDash([10, 6]);
      ctx.beginPath();
      ctx.moveTo(...at(...ends[0]));
      ctx.lineTo(...at(...ends[1]));
      ctx.stroke();
      ctx.setLineDash([]);
    }
  }
  for (const [r, c] of p.ends_px || []) {
    ctx.beginPath();
    ctx.arc(...at(c, r), 7, 0, 2 * Math.PI);
    ctx.stroke();
  }
  const [cr, cc] = calibration.measured.centre_px;
  const [mx, my] = at(cc, cr);
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(mx - 12, my); ctx.lineTo(mx + 12, my);
  ctx.moveTo(mx, my - 12); ctx.lineTo(mx, my + 12);
  ctx.stroke();
  const [kx, ky] = at(calibration.x, calibration.y);
  ctx.strokeStyle = "#ffffff";
  ctx.beginPath();
  ctx.arc(kx, ky, 4, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.font = "bold 15px system-ui, sans-serif";
  ctx.textAlign = "left";
  ctx.textBaseline = "top";
  const label = `preview: ${p.found ? (p.reliable ? "reliable" : "NOT reliable") : "no line"}`
    + (p.found ? ` · ${p.angle_deg >= 0 ? "+" : ""}${p.angle_deg.toFixed(1)}°` : "");
  ctx.fillStyle = "rgba(0, 0, 0, 0.6)";
  ctx.fillRect(ox + 6, oy + 6, ctx.measureText(label).width + 12, 24);
  ctx.fillStyle = PREVIEW;
  ctx.fillText(label, ox + 12, oy + 10);
}
