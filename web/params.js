// Detector parameter controls, built from GET /api/params/fields. Edits are coalesced and sent
// as one PATCH; a 422 shows its message next to the control it names. Sliders, switches and
// choices are live; a number box commits only on Enter, on leaving it, or on ArrowUp/ArrowDown
// (its stepper), so that a half-typed value (the "3" of "330") never reaches the detector.

import { api, ApiError } from "./api.js";

const DEBOUNCE_MS = 200;
// Folders as in the viser panel; a field not listed here still gets a control under "Other".
const GROUPS = [
  ["Frame", ["processing_width_px"]],
  ["Features", ["polarity", "sonar_normalise", "threshold_mode", "threshold_rows", "background_window_px", "contrast_min_gray",
    "contrast_noise_k", "width_min_px", "width_max_px", "gap_max_px", "bars_only", "wide_targets", "contrast_retry",
    "drop_edge_runs",
    "noisy_row_max_points", "row_step"]],
  ["Hough", ["angle_max_deg", "angle_step_deg", "intercept_bin_px", "intercept_window_bins", "refine"]],
  ["Reliability", ["min_votes", "min_vote_fraction", "min_peak_margin", "min_line_score"]],
];

// Sizes in px of the processing frame (frames wider than processing_width_px are downscaled to it):
// each control also shows what its value means in the input frame.
const PROCESSING_PX = ["background_window_px", "width_min_px", "width_max_px", "gap_max_px", "intercept_bin_px"];

// Processing px per input px for a frame `cols` wide under `params`.
export function processingScale(params, cols) {
  const width = params?.processing_width_px;
  return width == null || !cols || cols <= width ? 1 : width / cols;
}

// A slider step of about a thousandth of the range, rounded to a power of ten.
function floatStep(spec) {
  return 10 ** Math.floor(Math.log10((spec.max - spec.min) / 1000));
}

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "dataset") Object.assign(node.dataset, v);
    else if (v !== undefined) node.setAttribute(k, v);
  }
  node.append(...children);
  return node;
}

export class ParamsPanel {
  // onState(paramsResponse) runs after every state the server confirms (ours or anyone's).
  constructor(root, onState) {
    this.root = root;
    this.onState = onState;
    this.specs = [];
    this.controls = {}; // name -> {set(value), error element}
    this.pending = {};
    this.timer = null;
    this.inflight = null;
    this.version = null;
    this.params = null;      // the server's params as last applied
    this.frameShape = null;  // [rows, cols] of the live frames, for the input-px notes
  }

  value(name) {
    return this.params?.[name];
  }

  setFrameShape(shape) {
    if (this.frameShape && this.frameShape[0] === shape[0] && this.frameShape[1] === shape[1]) return;
    this.frameShape = shape;
    this.showInputPx();
  }

  // The note under each processing-px control: its value in input px at the live frame's size.
  showInputPx() {
    const cols = this.frameShape?.[1];
    const scale = processingScale(this.params, cols);
    for (const name of PROCESSING_PX) {
      const control = this.controls[name];
      if (!control) continue;
      const value = Number(control.current());
      control.unit.textContent = !cols ? "processing px"
        : scale === 1 ? `processing px = input px (frames ${cols} px wide run at native size)`
          : `processing px · ≈ ${Math.round(value / scale)} input px in the ${cols} px wide input frame`;
    }
  }

  async build() {
    this.specs = await api("GET", "/params/fields");
    const byName = Object.fromEntries(this.specs.map((s) => [s.name, s]));
    const listed = new Set(GROUPS.flatMap(([, names]) => names));
    const groups = [...GROUPS, ["Other", this.specs.map((s) => s.name).filter((n) => !listed.has(n))]];
    this.root.replaceChildren();
    for (const [title, names] of groups) {
      const present = names.filter((n) => byName[n]);
      if (!present.length) continue;
      const fieldset = el("fieldset", { class: "param-group" }, el("legend", {}, title));
      for (const name of present) fieldset.append(this.control(byName[name]));
      this.root.append(fieldset);
    }
  }

  control(spec) {
    const id = `param-${spec.name}`;
    const error = el("p", { class: "field-error", id: `${id}-error`, role: "alert", hidden: "" });
    const help = el("p", { class: "field-help", id: `${id}-help` }, spec.doc);
    const described = `${id}-help ${id}-error`;
    const row = el("div", { class: "param", dataset: { row: spec.name } });
    const label = () => el("label", { for: id }, spec.name);
    const send = (value) => { this.queue(spec.name, value); if (PROCESSING_PX.includes(spec.name)) this.showInputPx(); };
    let set;
    let current = () => this.params?.[spec.name];

    if (spec.type === "choice") {
      const options = el("div", { class: "segmented", role: "radiogroup", "aria-labelledby": `${id}-label` });
      const radios = spec.choices.map((choice, k) => {
        const radio = el("input", { type: "radio", name: id, id: k ? `${id}-${choice}` : id, value: choice,
          "aria-describedby": described, dataset: { param: spec.name } });
        radio.addEventListener("change", () => radio.checked && send(choice));
        options.append(el("span", {}, radio, el("label", { for: radio.id }, choice)));
        return radio;
      });
      row.append(el("span", { class: "param-name", id: `${id}-label` }, spec.name), options);
      set = (value) => radios.forEach((r) => { r.checked = r.value === value; });
    } else if (spec.type === "bool") {
      const box = el("input", { type: "checkbox", id, "aria-describedby": described, dataset: { param: spec.name } });
      box.addEventListener("change", () => send(box.checked));
      row.append(el("span", { class: "param-check" }, box, label()));
      set = (value) => { box.checked = value; };
    } else {
      const step = spec.type === "int" ? 1 : floatStep(spec);
      const parse = (text) => (spec.type === "int" ? Number.parseInt(text, 10) : Number.parseFloat(text));
      const slider = el("input", { type: "range", id, min: spec.min, max: spec.max, step,
        "aria-describedby": described, dataset: { param: spec.name } });
      // The box takes any text, so an out-of-range or malformed value reaches the server's validator.
      const box = el("input", { type: "text", inputmode: "decimal", class: "param-number",
        "aria-label": `${spec.name} value`, "aria-describedby": described, dataset: { param: spec.name } });
      // What the box showed when it was last committed, set from the server or moved by the
      // slider: typing that differs from it is an edit in progress, shown as such and kept
      // from server updates.
      let shown = "";
      slider.addEventListener("input", () => {
        box.value = shown = slider.value;
        row.classList.remove("editing");
        send(parse(slider.value));
      });
      const editing = () => box.value !== shown;
      const markEditing = () => row.classList.toggle("editing", editing());
      const typed = () => (box.value.trim() === "" ? NaN : Number(box.value));
      const commit = () => {
        if (!editing()) return;
        shown = box.value;
        markEditing();
        const value = typed();
        if (Number.isFinite(value)) slider.value = value;
        send(Number.isFinite(value) ? value : box.value);
      };
      box.addEventListener("input", markEditing);
      box.addEventListener("change", commit);  // on leaving the box
      box.addEventListener("keydown", (event) => {
        if (event.key === "Enter") {
          commit();
        } else if (event.key === "Escape") {
          box.value = shown;
          markEditing();
        } else if (event.key === "ArrowUp" || event.key === "ArrowDown") {
          event.preventDefault();
          const base = Number.isFinite(typed()) ? typed() : Number(slider.value);
          const next = base + (event.key === "ArrowUp" ? step : -step);
          box.value = String(spec.type === "int" ? Math.round(next) : Number(next.toPrecision(12)));
          commit();
        }
      });
      let off;
      if (spec.nullable) {
        // null means "never" for the only nullable field (noisy_row_max_points): offer it as a switch.
        off = el("input", { type: "checkbox", id: `${id}-off`, dataset: { paramNull: spec.name } });
        off.addEventListener("change", () => {
          slider.disabled = box.disabled = off.checked;
          send(off.checked ? null : parse(slider.value));
        });
      }
      row.append(el("div", { class: "param-head" }, label(), box),
        slider,
        ...(off ? [el("span", { class: "param-check" }, off, el("label", { for: off.id }, "off (none)"))] : []));
      current = () => box.value;
      set = (value) => {
        const isNull = value === null;
        if (off) { off.checked = isNull; slider.disabled = box.disabled = isNull; }
        if (isNull) return;
        slider.value = value;
        // An edit in progress keeps its text; the server's value shows once it is committed.
        if (!editing()) box.value = shown = String(value);
      };
    }
    const unit = el("p", { class: "field-unit", id: `${id}-unit` });
    row.append(...(PROCESSING_PX.includes(spec.name) ? [unit] : []), error, help);
    this.controls[spec.name] = { set, error, row, unit, current };
    return row;
  }

  queue(name, value) {
    this.pending[name] = value;
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.flush(), DEBOUNCE_MS);
  }

  async flush() {
    if (this.inflight) {
      // One PATCH at a time: later edits wait and go out together (the latest value wins).
      this.timer = setTimeout(() => this.flush(), DEBOUNCE_MS);
      return;
    }
    const patch = this.pending;
    this.pending = {};
    if (!Object.keys(patch).length) return;
    this.inflight = api("PATCH", "/params?source=ui", patch);
    try {
      const state = await this.inflight;
      for (const name of Object.keys(patch)) this.showError(name, null);
      this.apply(state);
    } catch (err) {
      const errors = err instanceof ApiError ? err.fieldErrors : {};
      const named = Object.keys(patch).filter((n) => errors[n]);
      if (!named.length) {
        for (const name of Object.keys(patch)) this.showError(name, err.message);
      }
      for (const name of named) this.showError(name, errors[name]);
      // A 422 rejects the whole PATCH: resend the fields that were fine on their own.
      for (const name of Object.keys(patch)) {
        if (!errors[name] && named.length && !(name in this.pending)) this.queue(name, patch[name]);
      }
    } finally {
      this.inflight = null;
    }
  }

  clearErrors() {
    for (const name of Object.keys(this.controls)) this.showError(name, null);
  }

  showError(name, text) {
    const control = this.controls[name];
    if (!control) return;
    control.error.textContent = text || "";
    control.error.hidden = !text;
    control.row.classList.toggle("invalid", Boolean(text));
  }

  // Show the server's params, except fields with an edit not yet sent (the operator's hand wins).
  apply(state) {
    this.version = state.version;
    this.params = state.params;
    for (const [name, value] of Object.entries(state.params)) {
      const control = this.controls[name];
      if (!control || name in this.pending) continue;
      if (!control.row.classList.contains("invalid")) control.set(value);
    }
    this.showInputPx();
    this.onState(state);
  }

  async refresh() {
    this.apply(await api("GET", "/params"));
  }
}
