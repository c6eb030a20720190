// The simulator's top-down map (source sim:<scenario>): the cable, the vehicle's track and
// where the cable was not tracked. North is up; metres are scaled to fit the canvas.

import { api } from "./api.js";

const COLORS = { cable: "#50a0ff", buried: "#5a5a5a", tracked: "#3cdc3c", untracked: "#ff2828", vehicle: "#ff00ff" };
const MARGIN_PX = 12;

export class SimMap {
  constructor(card, canvas, status) {
    this.card = card;
    this.canvas = canvas;
    this.status = status;
    this.spec = null;
    this.cable = null;
    this.track = [];  // {x, y, heading, tracked}
  }

  // Called with every source status; `tracking` is the service's newest state.
  async update(source, tracking) {
    const active = source?.kind === "sim";
    this.card.hidden = !active;
    if (!active) return;
    if (source.spec !== this.spec) {
      this.spec = source.spec;
      this.cable = await api("GET", "/sim/map");
      this.track = [];
    }
    const [sim, records] = await Promise.all([api("GET", "/sim"), api("GET", `/sim/records?since=${this.track.length}`)]);
    for (const r of records) this.track.push({ x: r.x_m, y: r.y_m, heading: r.heading_deg, tracked: tracking });
    this.status.textContent = `${sim.scenario} (seed ${sim.seed}) · ${sim.travelled_m.toFixed(1)} of ` +
      `${sim.cruise_length_m.toFixed(1)} m · off the cable ${sim.lateral_offset_m == null ? "–" :
        `${sim.lateral_offset_m.toFixed(2)} m`} · ${sim.lighting} · ${sim.commands_received} MAVLink commands` +
      (sim.ended ? " · ended" : "");
    this.draw();
  }

  draw() {
    const { canvas, cable } = this;
    const ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    if (!cable || cable.points_m.length < 2) return;
    const xs = cable.points_m.map((p) => p[0]), ys = cable.points_m.map((p) => p[1]);
    const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
    const scale = Math.min((canvas.width - 2 * MARGIN_PX) / Math.max(x1 - x0, 1),
                           (canvas.height - 2 * MARGIN_PX) / Math.max(y1 - y0, 1));
    const px = (x, y) => [MARGIN_PX + (x - x0) * scale, canvas.height - MARGIN_PX - (y - y0) * scale];
    ctx.lineWidth = 3;
    for (let i = 1; i < cable.points_m.length; i++) {
      ctx.strokeStyle = cable.buried[i] ? COLORS.buried : COLORS.cable;
      ctx.beginPath();
      ctx.moveTo(...px(...cable.points_m[i - 1]));
      ctx.lineTo(...px(...cable.points_m[i]));
      ctx.stroke();
    }
    ctx.lineWidth = 3;
    for (let i = 1; i < this.track.length; i++) {
      const a = this.track[i - 1], b = this.track[i];
      ctx.strokeStyle = b.tracked ? COLORS.tracked : COLORS.untracked;
      ctx.beginPath();
      ctx.moveTo(...px(a.x, a.y));
      ctx.lineTo(...px(b.x, b.y));
      ctx.stroke();
    }
    const last = this.track[this.track.length - 1];
    if (last) {
      const [cx, cy] = px(last.x, last.y);
      const h = (last.heading * Math.PI) / 180;  // compass: clockwise from north (up)
      ctx.fillStyle = COLORS.vehicle;
      ctx.beginPath();
      ctx.moveTo(cx + 9 * Math.sin(h), cy - 9 * Math.cos(h));
      ctx.lineTo(cx + 5 * Math.sin(h + 2.4), cy - 5 * Math.cos(h + 2.4));
      ctx.lineTo(cx + 5 * Math.sin(h - 2.4), cy - 5 * Math.cos(h - 2.4));
      ctx.fill();
    }
  }
}
