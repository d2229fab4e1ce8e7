// The planning station: a form, a to-scale section and the plan, talking only to the server's documented API.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);
const state = { space: null, estimate: null, plan: null, request: null, section: null, seq: 0, shown: 0, busy: false,
                pendingSince: null, uploads: 0 };
window.stationTimings = { replans: [], firstPlanMs: null };

// --- the API -------------------------------------------------------------------------------------------
function token() { return sessionStorage.getItem("targetmotion-token"); }

function askToken() {
  return new Promise((resolve) => {
    const dlg = $("token-dialog");
    dlg.addEventListener("close", () => { sessionStorage.setItem("targetmotion-token", $("token").value.trim()); resolve(); },
                         { once: true });
    if (!dlg.open) dlg.showModal();
  });
}

async function api(path, options = {}, retried = false) {
  const headers = Object.assign({}, options.headers || {});
  if (token()) headers["Authorization"] = "Bearer " + token();
  const response = await fetch(path, Object.assign({}, options, { headers }));
  if (response.status === 401 && !retried) { await askToken(); return api(path, options, true); }
  let body = null;
  try { body = await response.json(); } catch (e) { body = { detail: response.statusText }; }
  return { ok: response.ok, status: response.status, body };
}

function postJSON(path, doc) {
  return api(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(doc) });
}

function fieldOf(name) { return state.space ? state.space.fields.find((f) => f.name === name) : undefined; }

function errorText(body) {
  // A 422's field errors, one line each: the field in the user's words, the value given, the server's message.
  if (Array.isArray(body.detail)) {
    return body.detail.map((d) => {
      const loc = (d.loc || []).filter((p) => !["body", "params", "estimate", "query"].includes(p));
      const name = loc[loc.length - 1], f = fieldOf(name), msg = String(d.msg);
      const label = f ? f.label + (f.unit ? ` (${f.unit})` : "") : loc.join(".");
      const got = d.input !== undefined && d.input !== null && typeof d.input !== "object" ? `got ${d.input}; ` : "";
      return (label && !msg.includes(name) ? label + ": " : "") + got + msg;
    });
  }
  return [String(body.detail)];
}

function invalidFields(body) {
  return Array.isArray(body.detail) ? body.detail.map((d) => (d.loc || [])[d.loc.length - 1]).filter((n) => fieldOf(n)) : [];
}

// --- the form ------------------------------------------------------------------------------------------
const fmt = (v, digits = 3) => (v === null || v === undefined || !isFinite(v) ? "–" : Number(v).toFixed(digits));
const signed = (v, digits = 3) => (v === null || v === undefined ? "–" : (v >= 0 ? "+" : "−") + Math.abs(v).toFixed(digits));

function sliderValue(field, position) {
  const [lo, hi] = field.table_i;
  const t = position / 1000;
  return field.scale === "log" ? Math.exp(Math.log(lo) + t * (Math.log(hi) - Math.log(lo))) : lo + t * (hi - lo);
}

function sliderPosition(field, value) {
  const [lo, hi] = field.table_i;
  const t = field.scale === "log" ? (Math.log(value) - Math.log(lo)) / (Math.log(hi) - Math.log(lo)) : (value - lo) / (hi - lo);
  return Math.round(1000 * Math.min(1, Math.max(0, t)));
}

function tidy(v) { return Number(Number(v).toPrecision(4)); }

function buildForm(space) {
  for (const [id, options] of [["geometry", space.geometries], ["support", space.supports]]) {
    $(id).innerHTML = options.map((o) => `<option value="${o}">${o}</option>`).join("");
  }
  const box = $("fields");
  for (const f of space.fields) {
    const div = document.createElement("div");
    div.className = "field";
    const unit = f.unit ? ` (${f.unit})` : "";
    div.innerHTML = `<label for="f-${f.name}">${f.label}${unit}</label>` +
      `<input id="f-${f.name}" type="number" step="any" min="${f.min}" max="${f.max}">` +
      (f.slider ? `<input id="s-${f.name}" type="range" min="0" max="1000" aria-label="${f.label} (what if)">` : "") +
      `<span class="hint">${f.table_i ? `Table I ${tidy(f.table_i[0])}–${tidy(f.table_i[1])}${f.unit ? " " + f.unit : ""}; ` : ""}` +
      `allowed ${f.min}–${f.max}</span>`;
    box.appendChild(div);
    const num = $(`f-${f.name}`);
    num.value = f.default;
    num.addEventListener("input", () => { if (f.slider) $(`s-${f.name}`).value = sliderPosition(f, Number(num.value)); changed(); });
    if (f.slider) {
      const s = $(`s-${f.name}`);
      s.value = sliderPosition(f, f.default);
      s.addEventListener("input", () => { num.value = tidy(sliderValue(f, Number(s.value))); changed(); });
    }
  }
  $("indentation_mm").value = space.indentation_mm.default;
  $("tolerance_mm").value = space.tolerance_mm.default;
  $("f-target_depth_mm").value = space.default_target_depth_mm[$("geometry").value];
  $("geometry").addEventListener("change", () => {
    $("f-target_depth_mm").value = space.default_target_depth_mm[$("geometry").value];
    syncSliders();
    changed();
  });
  for (const id of ["support", "indentation_mm", "tolerance_mm", "zoom"]) $(id).addEventListener("input", changed);
  $("support").addEventListener("change", changed);
  $("zoom").addEventListener("change", () => draw());
}

function syncSliders() {
  for (const f of state.space.fields) if (f.slider) $(`s-${f.name}`).value = sliderPosition(f, Number($(`f-${f.name}`).value));
}

function formParams() {
  const params = { geometry: $("geometry").value, support: $("support").value };
  for (const f of state.space.fields) {
    const el = $(`f-${f.name}`);
    el.classList.remove("invalid");
    params[f.name] = Number(el.value);
  }
  return params;
}

function estimateFromForm(params) {
  // The loaded estimate, its means replaced by the form's values (its standard deviations kept).
  const e = Object.assign({}, state.estimate);
  const gel = params.gel_modulus_kpa;
  Object.assign(e, {
    geometry: params.geometry, support: params.support, gel_modulus_kpa: gel,
    skin_modulus_ratio: params.skin_modulus_mpa * 1000 / gel, target_modulus_ratio: params.target_modulus_mpa * 1000 / gel,
    skin_thickness_mm: params.skin_thickness_mm, target_depth_mm: params.target_depth_mm,
    target_diameter_mm: params.target_diameter_mm, offset_mm: params.offset_mm,
    support_removed_fraction: params.support_removed_fraction,
  });
  return e;
}

function loadEstimate(estimate, values) {
  state.estimate = estimate;
  const gel = estimate.gel_modulus_kpa;
  const set = { skin_modulus_mpa: estimate.skin_modulus_ratio * gel / 1000, target_modulus_mpa: estimate.target_modulus_ratio * gel / 1000,
                skin_thickness_mm: estimate.skin_thickness_mm, target_depth_mm: estimate.target_depth_mm,
                target_diameter_mm: estimate.target_diameter_mm, offset_mm: estimate.offset_mm, gel_modulus_kpa: gel,
                support_removed_fraction: estimate.support_removed_fraction };
  for (const [k, v] of Object.entries(set)) if (v !== undefined && $(`f-${k}`)) $(`f-${k}`).value = tidy(v);
  $("geometry").value = estimate.geometry; $("support").value = estimate.support;
  syncSliders();
  const rows = [["skin modulus ratio", estimate.skin_modulus_ratio, estimate.skin_modulus_ratio_sd, ""],
                ["target modulus ratio", estimate.target_modulus_ratio, estimate.target_modulus_ratio_sd, ""],
                ["skin thickness", estimate.skin_thickness_mm, estimate.skin_thickness_sd_mm, "mm"],
                ["target depth", estimate.target_depth_mm, estimate.target_depth_sd_mm, "mm"],
                ["target diameter", estimate.target_diameter_mm, estimate.target_diameter_sd_mm, "mm"],
                ["target offset", estimate.offset_mm, estimate.offset_sd_mm, "mm"]];
  // Two significant digits of the sd, and the mean to the same place: an sd of 0.002 mm must not read 0.00.
  const places = (sd) => (sd > 0 && isFinite(sd) ? Math.min(4, Math.max(2, 1 - Math.floor(Math.log10(sd)))) : 2);
  $("estimate-values").innerHTML = rows.map(([l, m, sd, u]) =>
    `<tr><td>${l}</td><td class="num" data-name="${l}">${fmt(m, places(sd))} ± ${fmt(sd, places(sd))} ${u}</td></tr>`).join("") +
    (values && values.residual_rms !== undefined ? `<tr><td>fit residual (RMS)</td><td class="num">${fmt(100 * values.residual_rms, 1)} %</td></tr>` : "");
  $("estimate").hidden = false;
  changed();
}

// --- planning ------------------------------------------------------------------------------------------
function changed() {
  // At most one update in flight: changes made meanwhile are gathered into the next one (a dragged slider sends
  // no more requests than the server answers, and never trips a rate limit).
  ++state.seq;
  if (state.pendingSince === null) state.pendingSince = performance.now();
  if (!state.busy) run();
}

async function run() {
  state.busy = true;
  while (state.pendingSince !== null) {
    const started = state.pendingSince, seq = state.seq;
    state.pendingSince = null;
    try { await update(seq, started); } catch (e) { showRefusal([`the server did not answer (${e.message})`], null, "error"); }
  }
  state.busy = false;
}

async function update(seq, started) {
  const params = formParams();
  const indentation = Number($("indentation_mm").value);
  const tolerance = Number($("tolerance_mm").value);
  const request = state.estimate
    ? { estimate: estimateFromForm(params), indentation_mm: indentation, tolerance_mm: tolerance }
    : { params, indentation_mm: indentation, tolerance_mm: tolerance };
  const [plan, section, sens] = await Promise.all([
    postJSON("/v1/plan", request),
    postJSON("/v1/section", { params }),
    postJSON("/v1/sensitivity", { params, indentation_mm: indentation,
                                  friction: state.estimate ? state.estimate.friction : state.space.friction.prior_mean }),
  ]);
  state.shown = seq;
  if (!plan.ok) {
    state.plan = null;
    if (plan.status === 422) showRefusal(errorText(plan.body), invalidFields(plan.body), "invalid input");
    else showRefusal(errorText(plan.body), null, `error ${plan.status}`);
  } else {
    state.plan = plan.body;
    state.request = request;
    showPlan(plan.body);
  }
  state.section = section.ok ? section.body : null;
  draw();
  drawSensitivity(sens.ok ? sens.body.parameters : []);
  const ms = performance.now() - started;
  window.stationTimings.replans.push(ms);
  if (window.stationTimings.firstPlanMs === null) window.stationTimings.firstPlanMs = performance.now();
  document.body.dataset.planned = String(seq);
}

function showRefusal(lines, invalid, label = "refused") {
  const invalidInput = Array.isArray(invalid) || label !== "refused";
  const status = $("status");
  status.textContent = label;
  status.className = "status refused";
  $("reasons").innerHTML = lines.map((l) => `<li>${escapeHTML(l)}</li>`).join("");
  if (invalidInput) {
    $("plan-table").innerHTML = ""; $("inputs-table").innerHTML = "";
    for (const name of invalid || []) $(`f-${name}`).classList.add("invalid");
  }
}

function escapeHTML(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c])); }

function showPlan(p) {
  const ok = p.status === "ok";
  if (ok) {
    $("status").textContent = "ok"; $("status").className = "status ok"; $("reasons").innerHTML = "";
  } else {
    showRefusal(p.reasons, null, "refused");
  }
  const pct = `${Math.round(100 * p.level)} %`;
  const aim = ok ? "" : " (not for aiming)";
  const rows = [
    ["target motion, planned aim", `<span id="motion" data-value="${p.motion_mm}">${fmt(p.motion_mm)}</span> mm`,
     `${pct}: ${fmt(p.motion_lo_mm)}–${fmt(p.motion_hi_mm)} mm`],
    ["entry shift (lateral)", `<span id="entry-shift" data-value="${p.entry_shift_mm}">${signed(p.entry_shift_mm)}</span> mm`,
     "from straight above the target" + aim],
    ["advance further by", `<span id="depth-correction">${signed(p.depth_correction_mm)}</span> mm`, "than the target's depth" + aim],
    ["insertion depth", `<span id="insertion-depth">${fmt(p.insertion_depth_mm)}</span> mm`, "from the entry point" + aim],
    ["residual miss", `<span id="residual">${fmt(p.residual_miss_mm)}</span> mm`,
     `at most <span id="bound">${fmt(p.residual_miss_hi_mm)}</span> mm at ${pct}; tolerance ${fmt(p.tolerance_mm, 2)} mm`],
    ["naive aim misses by", `<span id="naive-miss">${fmt(p.naive_miss_mm)}</span> mm`, "entering straight above the target"],
    ["displacement (planned)", `${signed(p.displacement_mm[0])}, ${signed(p.displacement_mm[1])} mm`, "lateral, axial"],
    ["model", `<span id="plan-model">${escapeHTML(p.model_version)}</span>`, `${p.input_samples} draws; ${fmt(p.elapsed_ms, 0)} ms` +
     (p.extrapolating ? "; extrapolating" : "")],
  ];
  $("plan-table").innerHTML = rows.map(([a, b, c]) =>
    `<tr><td>${a}<div class="muted small">${c}</div></td><td class="num">${b}</td></tr>`).join("");
  $("inputs-table").innerHTML = (p.inputs || []).map((i) =>
    `<tr><td>${escapeHTML(i.label)}<div class="muted small">${escapeHTML(i.source)}` +
    (i.bound_if_known_mm !== null && i.bound_if_known_mm !== undefined ? `; the bound if known: ${fmt(i.bound_if_known_mm)} mm` : "") +
    `</div></td><td class="num">${escapeHTML(i.stated)}</td></tr>`).join("");
}

// --- the section -----------------------------------------------------------------------------------------
function el(name, attrs, parent, text) {
  const e = document.createElementNS(SVGNS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}

function toImage(point, frame) {
  const rel = point.map((v, i) => v - frame.reference_origin_mm[i]);
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  return [dot(rel, frame.lateral_axis), dot(rel, frame.needle_direction)];
}

const pts = (list) => list.map(([x, y]) => `${x.toFixed(3)},${y.toFixed(3)}`).join(" ");

function viewBox(s, p) {
  const [lx0, lx1] = s.extent_mm.lateral, [d0, d1] = s.extent_mm.depth;
  if ($("zoom").value === "phantom") {
    const pad = 3;
    return [lx0 - pad, d0 - pad, lx1 - lx0 + 2 * pad, d1 - d0 + 2 * pad];
  }
  const c = s.target.centre_mm, r = s.target.radius_mm;
  const xs = [c[0] - r, c[0] + r, 0], ys = [c[1] + r];
  if (p) {
    for (const d of [p.displacement_mm, p.naive_displacement_mm]) { xs.push(c[0] + d[0] - r, c[0] + d[0] + r); ys.push(c[1] + d[1] + r); }
    if (p.entry_point_mm) {
      const e = toImage(p.entry_point_mm, s.frame), tip = e[1] + p.insertion_depth_mm, m = p.residual_miss_hi_mm;
      xs.push(e[0] - m, e[0] + m);
      ys.push(tip + m);
    }
  }
  const half = Math.max(12, (Math.max(...xs) - Math.min(...xs)) / 2 + 6);
  const mid = (Math.max(...xs) + Math.min(...xs)) / 2;
  const top = -6, bottom = Math.max(...ys) + 8;
  const size = Math.max(2 * half, bottom - top);
  return [mid - size / 2, top, size, size];
}

function draw() {
  const svg = $("section");
  svg.innerHTML = "";
  const s = state.section, p = state.plan;
  if (!s) return;
  const [x0, y0, w, h] = viewBox(s, p);
  svg.setAttribute("viewBox", `${x0} ${y0} ${w} ${h}`);
  const u = w / 100; // one hundredth of the view: line widths and text that stay legible at any zoom
  el("rect", { x: x0, y: y0, width: w, height: h, fill: "#ffffff" }, svg);
  el("polygon", { points: pts(s.phantom), fill: "#e8b08e", stroke: "#8a5a3c", "stroke-width": 0.15 * u }, svg);
  el("polygon", { points: pts(s.gel), fill: "#d7e9f3", stroke: "#6b8fa8", "stroke-width": 0.12 * u }, svg);
  for (const seg of s.supported) {
    el("polyline", { points: pts(seg), fill: "none", stroke: "#2b2b2b", "stroke-width": 0.8 * u }, svg);
  }
  const [cx, cy] = s.target.centre_mm, r = s.target.radius_mm;
  el("circle", { cx, cy, r, fill: "none", stroke: "#7a1f4d", "stroke-width": 0.3 * u, "stroke-dasharray": `${u} ${0.7 * u}` }, svg);
  const legend = [["#8a5a3c", "skin"], ["#6b8fa8", "gel"], ["#7a1f4d", "target at rest (dashed) and where it moves"]];
  if (p) {
    const naiveEntry = toImage(p.naive_entry_point_mm, s.frame);
    // The naive path: straight above the target at rest, to its depth.
    el("line", { x1: naiveEntry[0], y1: naiveEntry[1], x2: cx, y2: cy, stroke: "#c2410c", "stroke-width": 0.35 * u,
                 "stroke-dasharray": `${1.2 * u} ${0.8 * u}` }, svg);
    const nd = p.naive_displacement_mm;
    el("circle", { cx: cx + nd[0], cy: cy + nd[1], r, fill: "none", stroke: "#c2410c", "stroke-width": 0.25 * u,
                   "stroke-dasharray": `${0.5 * u} ${0.5 * u}` }, svg);
    legend.push(["#c2410c", "naive path, and the target with it"]);
    const d = p.displacement_mm;
    el("circle", { cx: cx + d[0], cy: cy + d[1], r, fill: "#7a1f4d", "fill-opacity": 0.25, stroke: "#7a1f4d", "stroke-width": 0.3 * u }, svg);
    arrow(svg, [cx, cy], [cx + d[0], cy + d[1]], "#7a1f4d", u);
    if (p.entry_point_mm) {
      const e = toImage(p.entry_point_mm, s.frame);
      const tip = [e[0], e[1] + p.insertion_depth_mm];
      el("line", { x1: e[0], y1: e[1] - 1, x2: tip[0], y2: tip[1], stroke: "#1f5fbf", "stroke-width": 0.45 * u }, svg);
      el("circle", { cx: tip[0], cy: tip[1], r: p.residual_miss_hi_mm, fill: "#15803d", "fill-opacity": 0.12, stroke: "#15803d",
                     "stroke-width": 0.2 * u, "stroke-dasharray": `${0.6 * u} ${0.4 * u}` }, svg);
      el("circle", { cx: tip[0], cy: tip[1], r: 0.6 * u, fill: "#1f5fbf" }, svg);
      legend.push(["#1f5fbf", "planned path and tip"], ["#15803d", `${Math.round(100 * p.level)} % region of the target's centre`]);
      const yShift = Math.min(naiveEntry[1], e[1]) - 2.5;
      el("line", { x1: e[0], y1: yShift, x2: e[0], y2: e[1], stroke: "#1f5fbf", "stroke-width": 0.15 * u }, svg);
      el("line", { x1: naiveEntry[0], y1: yShift, x2: naiveEntry[0], y2: naiveEntry[1], stroke: "#c2410c", "stroke-width": 0.15 * u }, svg);
      if (Math.abs(p.entry_shift_mm) > 1e-3) arrow(svg, [naiveEntry[0], yShift], [e[0], yShift], "#1f5fbf", u);
      el("text", { x: (naiveEntry[0] + e[0]) / 2, y: yShift - 2 * u, "font-size": 2.6 * u, "text-anchor": "middle", fill: "#1f5fbf",
                   "font-family": "sans-serif" }, svg, `entry shift ${signed(p.entry_shift_mm, 2)} mm`);
    }
  }
  // Scale bar and the frame.
  const bar = w > 60 ? 20 : w > 25 ? 10 : 5;
  const bx = x0 + 4 * u, by = y0 + h - 5 * u;
  el("line", { x1: bx, y1: by, x2: bx + bar, y2: by, stroke: "#1d2430", "stroke-width": 0.6 * u }, svg);
  el("text", { x: bx + bar / 2, y: by - 1.2 * u, "font-size": 2.6 * u, "text-anchor": "middle", fill: "#1d2430", "font-family": "sans-serif" },
     svg, `${bar} mm`);
  const fx = x0 + w - 18 * u, fy = y0 + h - 16 * u;
  arrow(svg, [fx, fy], [fx + 10 * u, fy], "#1d2430", u);
  arrow(svg, [fx, fy], [fx, fy + 10 * u], "#1d2430", u);
  el("text", { x: fx + 11 * u, y: fy + u, "font-size": 2.4 * u, fill: "#1d2430", "font-family": "sans-serif" }, svg, "lateral");
  el("text", { x: fx + u, y: fy + 13.5 * u, "font-size": 2.4 * u, fill: "#1d2430", "font-family": "sans-serif" }, svg, "depth");
  $("legend").innerHTML = legend.map(([c, t]) => `<li><i style="border-color:${c}"></i>${t}</li>`).join("");
}

function arrow(svg, from, to, colour, u) {
  const [x1, y1] = from, [x2, y2] = to;
  const len = Math.hypot(x2 - x1, y2 - y1);
  el("line", { x1, y1, x2, y2, stroke: colour, "stroke-width": 0.3 * u }, svg);
  if (len < 1e-9) return;
  const head = Math.min(1.5 * u, 0.6 * len + 0.6 * u), ux = (x2 - x1) / len, uy = (y2 - y1) / len;
  const a = [x2 - head * ux + 0.5 * head * uy, y2 - head * uy - 0.5 * head * ux], b = [x2 - head * ux - 0.5 * head * uy, y2 - head * uy + 0.5 * head * ux];
  el("polygon", { points: pts([[x2, y2], a, b]), fill: colour }, svg);
}

function drawSensitivity(rows) {
  const svg = $("sensitivity");
  svg.innerHTML = "";
  const rowH = 22, left = 190, width = 420;
  svg.setAttribute("viewBox", `0 0 ${width} ${rowH * Math.max(rows.length, 1) + 22}`);
  const biggest = Math.max(1e-6, ...rows.map((r) => Math.abs(r.change_mm || 0)));
  const mid = left + (width - left - 70) / 2, scale = (width - left - 70) / 2 / biggest;
  el("line", { x1: mid, y1: 0, x2: mid, y2: rowH * rows.length, stroke: "#98a2b3", "stroke-width": 1 }, svg);
  rows.forEach((r, i) => {
    const y = i * rowH;
    const step = r.kind === "factor" ? `×${r.step}` : `±${r.step} ${r.unit}`;
    el("text", { x: left - 6, y: y + 15, "font-size": 12, "text-anchor": "end", fill: "#1d2430", "font-family": "sans-serif" }, svg,
       `${r.label} ${step}`);
    const known = r.change_mm !== null && r.change_mm !== undefined;
    const len = known ? r.change_mm * scale : 0;
    if (known) {
      el("rect", { x: Math.min(mid, mid + len), y: y + 4, width: Math.max(Math.abs(len), 0.5), height: rowH - 8,
                   fill: r.change_mm >= 0 ? "#1f5fbf" : "#c2410c" }, svg);
    }
    el("text", { x: width - 4, y: y + 15, "font-size": 12, "text-anchor": "end", fill: "#1d2430", "font-family": "sans-serif",
                 "data-name": r.name }, svg, known ? `${signed(r.change_mm)} mm` : "at its limit");
  });
  el("text", { x: mid, y: rowH * rows.length + 16, "font-size": 11, "text-anchor": "middle", fill: "#667085", "font-family": "sans-serif" },
     svg, "change of the target motion (mm)");
}

// --- uploads -----------------------------------------------------------------------------------------------
async function upload(file) {
  const name = file.name.toLowerCase();
  const status = $("upload-status");
  if (name.endsWith(".json")) {
    let doc;
    try { doc = JSON.parse(await file.text()); } catch (e) { status.textContent = "not a JSON file: " + e.message; return; }
    const estimate = doc.estimate || doc;
    status.textContent = "estimate loaded";
    loadEstimate(estimate, doc.segmentation);
    return;
  }
  const suffix = name.includes(".") ? name.slice(name.lastIndexOf(".") + 1) : "dcm";
  const format = suffix === "dicom" ? "dcm" : suffix;
  const query = new URLSearchParams({ format, geometry: $("geometry").value, support: $("support").value,
                                      gel_modulus_kpa: $("f-gel_modulus_kpa").value });
  const spacing = $("pixel-spacing").value.trim();
  if (spacing) query.set("pixel_spacing_mm", spacing);
  status.textContent = "reconstructing the modulus map…";
  const mine = ++state.uploads;
  const response = await api("/v1/estimate?" + query, { method: "POST", headers: { "Content-Type": "application/octet-stream" },
                                                         body: await file.arrayBuffer() });
  if (mine !== state.uploads) return; // cleared, or another image chosen, meanwhile
  if (!response.ok) { status.textContent = "the image was refused: " + errorText(response.body).join("; "); return; }
  status.textContent = `estimated from the image in ${fmt(response.body.reconstruction.seconds, 1)} s of reconstruction`;
  loadEstimate(response.body.estimate, response.body.segmentation);
}

function setupUpload() {
  $("upload").addEventListener("change", () => { if ($("upload").files.length) upload($("upload").files[0]); });
  const drop = $("drop");
  drop.addEventListener("dragover", (e) => { e.preventDefault(); drop.classList.add("over"); });
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (e) => { e.preventDefault(); drop.classList.remove("over"); if (e.dataTransfer.files.length) upload(e.dataTransfer.files[0]); });
  $("clear-estimate").addEventListener("click", () => {
    state.uploads++;
    state.estimate = null;
    $("estimate").hidden = true;
    changed();
  });
}

// --- export ------------------------------------------------------------------------------------------------
function download(blob, name) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

function svgText() {
  const svg = $("section").cloneNode(true);
  svg.setAttribute("width", 800); svg.setAttribute("height", 800);
  return new XMLSerializer().serializeToString(svg);
}

function setupExport() {
  $("export-json").addEventListener("click", () => {
    if (state.plan) download(new Blob([JSON.stringify({ request: state.request, plan: state.plan }, null, 1)], { type: "application/json" }), "plan.json");
  });
  $("export-svg").addEventListener("click", () => download(new Blob([svgText()], { type: "image/svg+xml" }), "section.svg"));
  $("export-png").addEventListener("click", () => {
    const img = new Image();
    img.onload = () => {
      const canvas = document.createElement("canvas");
      canvas.width = 1600; canvas.height = 1600;
      canvas.getContext("2d").drawImage(img, 0, 0, 1600, 1600);
      canvas.toBlob((b) => download(b, "section.png"), "image/png");
    };
    img.src = "data:image/svg+xml;charset=utf-8," + encodeURIComponent(svgText());
  });
}

// --- start -------------------------------------------------------------------------------------------------
async function start() {
  const space = await api("/v1/space");
  if (!space.ok) { $("upload-status").textContent = "the server did not answer: " + errorText(space.body).join("; "); return; }
  state.space = space.body;
  $("model-version").textContent = "model: " + space.body.model_version;
  buildForm(space.body);
  setupUpload();
  setupExport();
  changed();
}

start();
