// jaxpalp live view: polls /api/state and draws every figure as SVG (no library, no
// remote asset). Numbers are shown with fixed decimals; each cell keeps the logged value
// in data-value.
"use strict";

const NS = "http://www.w3.org/2000/svg";
const POLL_MS = 250;
const DIR_COLOR = { lateral: "#1565c0", longitudinal: "#e65100" };
const COND_COLOR = { d2: "#b71c1c", d4: "#e65100", d6: "#2e7d32", d8: "#1565c0", none: "#616161" };
let version = "";
let signalFile = null;

function el(tag, attrs, parent, text) {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  if (parent) parent.appendChild(e);
  return e;
}
function clear(svg) { while (svg.firstChild) svg.removeChild(svg.firstChild); return svg; }
function fmt(v, d) { return v === null || v === undefined ? "-" : Number(v).toFixed(d); }
function scale(d0, d1, r0, r1) {
  const s = (v) => r0 + (d1 === d0 ? 0.5 : (v - d0) / (d1 - d0)) * (r1 - r0);
  s.domain = [d0, d1];
  return s;
}
function extent(vals, pad) {
  const f = vals.filter((v) => v !== null && Number.isFinite(v));
  if (!f.length) return [0, 1];
  let lo = Math.min(...f), hi = Math.max(...f);
  if (hi === lo) { lo -= 1; hi += 1; }
  const p = (hi - lo) * (pad || 0);
  return [lo - p, hi + p];
}
function ticks(lo, hi, n) {
  const step0 = (hi - lo) / (n || 5);
  const mag = Math.pow(10, Math.floor(Math.log10(step0)));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= step0);
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + 1e-9 * step; t += step) out.push(+t.toFixed(10));
  return out;
}
function axes(svg, x, y, box, xl, yl) {
  const g = el("g", { class: "axis" }, svg);
  el("line", { x1: box.l, x2: box.r, y1: box.b, y2: box.b }, g);
  el("line", { x1: box.l, x2: box.l, y1: box.t, y2: box.b }, g);
  if (x) for (const t of ticks(x.domain[0], x.domain[1], 6)) {
    el("line", { x1: x(t), x2: x(t), y1: box.b, y2: box.b + 4 }, g);
    el("text", { x: x(t), y: box.b + 15, "text-anchor": "middle" }, g, String(t));
  }
  if (y) for (const t of ticks(y.domain[0], y.domain[1], 4)) {
    el("line", { x1: box.l - 4, x2: box.l, y1: y(t), y2: y(t) }, g);
    el("text", { x: box.l - 6, y: y(t) + 4, "text-anchor": "end" }, g, String(t));
  }
  if (xl) el("text", { x: (box.l + box.r) / 2, y: box.b + 28, "text-anchor": "middle" }, g, xl);
  if (yl) el("text", { x: 12, y: (box.t + box.b) / 2, transform: `rotate(-90 12 ${(box.t + box.b) / 2})`, "text-anchor": "middle" }, g, yl);
}
function path(pts) {
  let d = "", pen = false;
  for (const [a, b] of pts) {
    if (!Number.isFinite(a) || !Number.isFinite(b)) { pen = false; continue; }
    d += (pen ? "L" : "M") + a.toFixed(1) + " " + b.toFixed(1);
    pen = true;
  }
  return d;
}
function cell(tr, cls, v, d) {
  const td = document.createElement("td");
  td.className = cls;
  td.textContent = typeof v === "string" ? v : fmt(v, d);
  if (typeof v !== "string") td.dataset.value = v === null || v === undefined ? "" : String(v);
  tr.appendChild(td);
}

function drawStatus(s) {
  const st = document.getElementById("status");
  const k = s.status.state;
  st.dataset.state = k;
  let text = k;
  if (k === "aborted" || k === "interrupted") text += ` (${s.status.cause}: ${s.status.detail})`;
  if (k === "stopped") text += " (no process is writing the log: resume it to go on)";
  if (s.status.resumed) text += `, resumed ${s.status.resumed}x`;
  st.textContent = text;
  document.getElementById("kind").textContent = { calibration: "calibration", survey: "survey" }[s.kind] || "palpation session";
  document.getElementById("log").textContent = s.log;
  const last = s.status.last_record_unix_s;
  document.getElementById("updated").textContent = last ? "last record " + new Date(last * 1000).toLocaleTimeString() : "";
  const er = document.getElementById("error");
  er.hidden = !s.error;
  er.textContent = s.error ? "cannot read the log: " + s.error : "";
  const co = document.getElementById("corrupt");
  co.hidden = !s.corrupt;
  co.textContent = s.corrupt ? "corrupt last line (not shown): " + s.corrupt : "";
}

function drawTable(s) {
  const tb = document.querySelector("#sweeps tbody");
  tb.textContent = "";
  for (const r of s.sweeps) {
    const tr = document.createElement("tr");
    tr.dataset.sequence = r.sequence;
    if (r.valid === false) tr.className = "rejected";
    cell(tr, "sweep", String(r.sweep));
    cell(tr, "direction", r.direction);
    cell(tr, "stiffness", r.stiffness_nm_per_rad, 2);
    cell(tr, "prominence", r.prominence_n, 3);
    cell(tr, "peak_width", r.peak_width_mm, 2);
    cell(tr, "p_nodule", r.p_nodule, 5);
    cell(tr, "max_p_depth", r.max_p_depth, 3);
    cell(tr, "info_gain", r.info_gain_nats, 3);
    cell(tr, "x_n", r.x_n_mm, 1);
    cell(tr, "y_n", r.y_n_mm, 1);
    cell(tr, "compute_ms", r.compute_ms, 1);
    tb.appendChild(tr);
  }
  const res = document.getElementById("result");
  const r = s.result;
  if (!r) { res.textContent = ""; return; }
  res.dataset.depth = r.depth_mm;
  res.textContent = r.detected
    ? `nodule detected: P(N) = ${fmt(r.p_nodule, 5)}, depth ${fmt(r.depth_mm, 2)} mm (max P(d) = ${fmt(r.max_p_depth, 2)})` +
      (r.x_mm !== null ? `, (x, y) = (${fmt(r.x_mm, 1)}, ${fmt(r.y_mm, 1)}) mm` : "") + `, ${r.sweeps} sweeps`
    : `no nodule: P(N) = ${fmt(r.p_nodule, 5)}, ${r.sweeps} sweeps`;
}

function drawHeat(s) {
  const svg = clear(document.getElementById("heat"));
  const rows = s.sweeps.filter((r) => r.p_depth);
  const d = s.depths_mm;
  const box = { l: 50, r: 450, t: 10, b: 215 };
  if (!rows.length || !d.length) { el("text", { x: 230, y: 120, "text-anchor": "middle", class: "lbl" }, svg, "no belief yet"); return; }
  const step = d.length > 1 ? d[1] - d[0] : 1;
  const x = scale(d[0] - step / 2, d[d.length - 1] + step / 2, box.l, box.r);
  const h = (box.b - box.t) / Math.max(rows.length, 1);
  rows.forEach((r, i) => {
    const pmax = Math.max(...r.p_depth);
    r.p_depth.forEach((p, j) => {
      const a = Math.sqrt(p / Math.max(pmax, 1e-12));
      el("rect", { x: x(d[j] - step / 2), y: box.t + i * h, width: x(d[j] + step / 2) - x(d[j] - step / 2) + 0.5, height: h + 0.5, fill: `rgba(21,101,192,${a.toFixed(3)})` }, svg);
    });
    if (r.depth_mm !== null) el("circle", { cx: x(r.depth_mm), cy: box.t + (i + 0.5) * h, r: 2.5, fill: "#e65100" }, svg);
  });
  axes(svg, x, null, box, "depth (mm); dot: Eq. 5 estimate", "sweep");
  rows.forEach((r, i) => el("text", { x: box.l - 6, y: box.t + (i + 0.5) * h + 4, "text-anchor": "end", class: "lbl" }, svg, rows.length <= 15 || i % 2 === 0 ? String(r.sweep) : ""));
}

function drawPd(s) {
  const svg = clear(document.getElementById("pd"));
  const rows = s.sweeps.filter((r) => r.p_depth);
  const est = document.getElementById("estimate");
  const box = { l: 50, r: 450, t: 10, b: 215 };
  const d = s.depths_mm;
  if (!rows.length) { est.textContent = ""; el("text", { x: 230, y: 120, "text-anchor": "middle", class: "lbl" }, svg, "no belief yet"); return; }
  const r = rows[rows.length - 1];
  const step = d.length > 1 ? d[1] - d[0] : 1;
  const x = scale(d[0] - step / 2, d[d.length - 1] + step / 2, box.l, box.r);
  const y = scale(0, Math.max(...r.p_depth) * 1.1, box.b, box.t);
  if (r.interval_mm) el("rect", { x: x(r.interval_mm[0]), y: box.t, width: x(r.interval_mm[1]) - x(r.interval_mm[0]), height: box.b - box.t, fill: "#ffe0b2" }, svg);
  r.p_depth.forEach((p, j) => el("rect", { x: x(d[j] - step * 0.4), y: y(p), width: x(d[j] + step * 0.4) - x(d[j] - step * 0.4), height: box.b - y(p), fill: "#1565c0" }, svg));
  if (r.depth_mm !== null) el("line", { x1: x(r.depth_mm), x2: x(r.depth_mm), y1: box.t, y2: box.b, stroke: "#e65100", "stroke-width": 2 }, svg);
  axes(svg, x, y, box, "depth (mm); shaded: 90 % interval", "P(d)");
  est.dataset.depth = r.depth_mm;
  est.textContent = `after sweep ${r.sweep}: ${fmt(r.depth_mm, 2)} mm` +
    (r.interval_mm ? `, 90 % [${fmt(r.interval_mm[0], 2)}, ${fmt(r.interval_mm[1], 2)}] mm` : "");
}

function drawKlk(s) {
  const svg = clear(document.getElementById("klk"));
  const rows = s.sweeps;
  const n = Math.max(rows.length, 1);
  const x = scale(0.5, n + 0.5, 50, 450);
  const b1 = { l: 50, r: 450, t: 10, b: 100 }, b2 = { l: 50, r: 450, t: 130, b: 215 };
  const ig = rows.map((r) => r.info_gain_nats);
  const y1 = scale(0, Math.max(extent(ig)[1], s.thresholds.info_gain || 0.02), b1.b, b1.t);
  rows.forEach((r) => {
    if (r.info_gain_nats === null) return;
    el("rect", { x: x(r.sweep) - 8, y: y1(r.info_gain_nats), width: 16, height: b1.b - y1(r.info_gain_nats), fill: DIR_COLOR[r.direction] }, svg);
  });
  if (s.thresholds.info_gain) el("line", { x1: b1.l, x2: b1.r, y1: y1(s.thresholds.info_gain), y2: y1(s.thresholds.info_gain), stroke: "#c62828", "stroke-dasharray": "4 3" }, svg);
  axes(svg, null, y1, b1, null, "KL nats");
  const ks = rows.map((r) => r.stiffness_nm_per_rad);
  const y2 = scale(Math.min(0.65, ...ks), Math.max(0.94, ...ks), b2.b, b2.t);
  el("path", { d: path(rows.map((r) => [x(r.sweep), y2(r.stiffness_nm_per_rad)])), stroke: "#999", fill: "none" }, svg);
  rows.forEach((r) => el("circle", { cx: x(r.sweep), cy: y2(r.stiffness_nm_per_rad), r: 4, fill: DIR_COLOR[r.direction] }, svg));
  axes(svg, n <= 30 ? scale(0.5, n + 0.5, 50, 450) : null, y2, b2, "sweep (blue lateral, orange longitudinal)", "K Nm/rad");
}

function drawPlan(s) {
  const svg = clear(document.getElementById("plan"));
  const xs = [], ys = [];
  const lines = s.sweeps.map((r) => {
    const [x0, y0] = r.start_mm;
    const [x1, y1] = r.end_mm;
    xs.push(x0, x1); ys.push(y0, y1);
    return [x0, y0, x1, y1, r];
  });
  // the simulated rig's nodules, where its description (in the log header) names them
  const rig = s.rig || {};
  const nods = (rig.nodule ? [rig.nodule] : rig.phantom || []).filter((n) => n && n.x_mm !== undefined);
  for (const n of nods) { xs.push(n.x_mm); ys.push(n.y_mm); }
  if (!lines.length) { el("text", { x: 230, y: 120, "text-anchor": "middle", class: "lbl" }, svg, "no sweep yet"); return; }
  const box = { l: 50, r: 450, t: 10, b: 215 };
  let [xa, xb] = extent(xs, 0.08), [ya, yb] = extent(ys, 0.08);
  // equal scales in x and y
  const k = Math.min((box.r - box.l) / (xb - xa), (box.b - box.t) / (yb - ya));
  const cx = (xa + xb) / 2, cy = (ya + yb) / 2;
  xa = cx - (box.r - box.l) / 2 / k; xb = cx + (box.r - box.l) / 2 / k;
  ya = cy - (box.b - box.t) / 2 / k; yb = cy + (box.b - box.t) / 2 / k;
  const x = scale(xa, xb, box.l, box.r), y = scale(ya, yb, box.b, box.t);
  for (const [x0, y0, x1, y1, r] of lines) {
    el("line", { x1: x(x0), y1: y(y0), x2: x(x1), y2: y(y1), stroke: DIR_COLOR[r.direction], "stroke-width": 2, opacity: 0.7 }, svg);
    if (r.x_n_mm !== null && r.y_n_mm !== null) el("circle", { cx: x(r.x_n_mm), cy: y(r.y_n_mm), r: 3, fill: DIR_COLOR[r.direction] }, svg);
  }
  for (const n of nods) el("circle", { cx: x(n.x_mm), cy: y(n.y_mm), r: 8 * k, fill: "none", stroke: "#2e7d32", "stroke-dasharray": "3 2", class: "nodule" }, svg);
  const r = s.result;
  const xy = document.getElementById("xy");
  if (r && r.x_mm !== null && r.y_mm !== null) {
    el("path", { d: `M${x(r.x_mm) - 7} ${y(r.y_mm) - 7}L${x(r.x_mm) + 7} ${y(r.y_mm) + 7}M${x(r.x_mm) - 7} ${y(r.y_mm) + 7}L${x(r.x_mm) + 7} ${y(r.y_mm) - 7}`, stroke: "#c62828", "stroke-width": 2.5 }, svg);
    xy.textContent = `estimate (${fmt(r.x_mm, 1)}, ${fmt(r.y_mm, 1)}) mm`;
  } else {
    xy.textContent = "dots: measured (x_n, y_n); the estimate when the session ends";
  }
  axes(svg, x, y, box, "x (mm)" + (nods.length ? "; dashed: simulated nodule (16 mm)" : ""), "y (mm)");
}

function lastRecording(s) {
  const seq = [];
  for (const r of s.sweeps) if (r.recording) seq.push([r.time_unix_s || 0, r.recording.file]);
  for (const a of s.aborts) if (a.recording) seq.push([a.time_unix_s || 0, a.recording.file]);
  if (!seq.length) return null;
  seq.sort((a, b) => a[0] - b[0]);
  return seq[seq.length - 1][1];
}

let signalBusy = false;
let latest = null;
function maybeSignal() {
  if (signalBusy || !latest || latest.kind !== "session") return;
  const file = lastRecording(latest);
  if (!file || file === signalFile) return;
  signalBusy = true;
  drawSignal(file).catch(() => {}).finally(() => { signalBusy = false; });
}

async function drawSignal(file) {
  const resp = await fetch("/api/signal?file=" + encodeURIComponent(file));
  const g = await resp.json();
  if (g.error) { signalFile = file; document.getElementById("signal-title").textContent = g.error; return; }
  signalFile = file;
  const svg = clear(document.getElementById("signal"));
  svg.dataset.file = file;
  const box = { l: 55, r: 930, t: 10, b: 220 };
  const all = g.raw.force_n.concat(g.smoothed ? g.smoothed.force_n : [], g.baseline ? g.baseline.force_n : []);
  const x = scale(g.raw.t_s[0], g.raw.t_s[g.raw.t_s.length - 1], box.l, box.r);
  const y = scale(...extent(all, 0.05), box.b, box.t);
  if (g.window_s) el("rect", { x: x(g.window_s[0]), y: box.t, width: Math.max(0, x(g.window_s[1]) - x(g.window_s[0])), height: box.b - box.t, fill: "#e3f2fd" }, svg);
  el("path", { d: path(g.raw.t_s.map((t, i) => [x(t), y(g.raw.force_n[i])])), stroke: "#bbb", fill: "none", "stroke-width": 0.8 }, svg);
  if (g.smoothed) el("path", { d: path(g.smoothed.t_s.map((t, i) => [x(t), y(g.smoothed.force_n[i])])), stroke: "#1565c0", fill: "none", "stroke-width": 1.6 }, svg);
  if (g.baseline) el("path", { d: path(g.baseline.t_s.map((t, i) => [x(t), y(g.baseline.force_n[i])])), stroke: "#e65100", fill: "none", "stroke-width": 1.6, "stroke-dasharray": "6 3" }, svg);
  if (g.peak) {
    const p = g.peak;
    el("line", { x1: x(p.t_s), x2: x(p.t_s), y1: y(p.baseline_n), y2: y(p.force_n), stroke: "#c62828", "stroke-width": 2 }, svg);
    el("circle", { cx: x(p.t_s), cy: y(p.force_n), r: 4, fill: "#c62828" }, svg);
  }
  axes(svg, x, y, box, "time (s); grey raw, blue Savitzky-Golay, orange dashed ALS baseline, shaded P3 window, red peak / prominence", "force (N)");
  const title = document.getElementById("signal-title");
  title.dataset.prominence = g.peak ? g.peak.prominence_n : "";
  title.textContent = `sweep ${g.sequence + 1}${g.aborted ? " (aborted, partial)" : ""}: ${g.direction}, K = ${fmt(g.stiffness_nm_per_rad, 2)} Nm/rad` +
    (g.peak ? `, prominence ${fmt(g.peak.prominence_n, 3)} N` : "") + (g.note ? ` (${g.note})` : "");
}

// the tactile map of the last lateral sweep: the one whose map gives x_n (Fig. 7B)
let tactileFile = null;
async function maybeTactile(s) {
  const lat = s.sweeps.filter((r) => r.direction === "lateral" && r.recording);
  if (!lat.length) return;
  const file = lat[lat.length - 1].recording.file;
  if (file === tactileFile) return;
  tactileFile = file;
  const resp = await fetch("/api/tactile?file=" + encodeURIComponent(file));
  const g = await resp.json();
  if (g.error) { document.getElementById("tactile-title").textContent = g.error; return; }
  drawTactile(g.tactile, g.sequence);
}

function drawTactile(t, seq) {
  const svg = clear(document.getElementById("tactile"));
  const title = document.getElementById("tactile-title");
  svg.dataset.sequence = seq;
  if (!t) { title.textContent = `sweep ${seq + 1}: no tactile stream`; return; }
  title.textContent = `sweep ${seq + 1} (lateral): ${t.kind}`;
  const box = { l: 50, r: 450, t: 10, b: 215 };
  const xs = t.x_mm.concat(t.x_n_mm !== null ? [t.x_n_mm] : []);
  let [xa, xb] = extent(xs, 0.25), [ya, yb] = extent(t.y_mm, 0.25);
  const k = Math.min((box.r - box.l) / (xb - xa), (box.b - box.t) / (yb - ya));
  const cx = (xa + xb) / 2, cy = (ya + yb) / 2;
  const x = scale(cx - (box.r - box.l) / 2 / k, cx + (box.r - box.l) / 2 / k, box.l, box.r);
  const y = scale(cy - (box.b - box.t) / 2 / k, cy + (box.b - box.t) / 2 / k, box.b, box.t);
  const vals = t.value.filter((v) => v !== null);
  const vmax = Math.max(...vals), vmin = Math.min(...vals);  // colour: min to max (values printed)
  t.value.forEach((v, i) => {
    const a = v === null || vmax <= vmin ? 0 : 0.1 + 0.9 * (v - vmin) / (vmax - vmin);
    el("circle", { cx: x(t.x_mm[i]), cy: y(t.y_mm[i]), r: 2.4 * k, fill: `rgba(198,40,40,${a.toFixed(3)})`, stroke: "#555" }, svg);
    el("text", { x: x(t.x_mm[i]), y: y(t.y_mm[i]) + 4, "text-anchor": "middle", class: "lbl" }, svg, v === null ? "-" : v.toFixed(3));
  });
  if (t.x_n_mm !== null) {
    el("line", { x1: x(t.x_n_mm), x2: x(t.x_n_mm), y1: box.t, y2: box.b, stroke: "#1565c0", "stroke-width": 2 }, svg);
    el("text", { x: x(t.x_n_mm) + 4, y: box.t + 12, class: "lbl" }, svg, `x_n = ${t.x_n_mm.toFixed(1)} mm`);
  }
  axes(svg, x, y, box, "x (mm)", "y (mm)");
}

function drawCalibration(s) {
  document.getElementById("design").textContent = `${s.design}: ${s.directions.join(", ")}`;
  const prog = document.getElementById("progress");
  prog.dataset.done = s.done; prog.dataset.total = s.total;
  prog.textContent = `${s.done} / ${s.total}`;
  document.getElementById("bar").style.width = (100 * s.done / Math.max(s.total, 1)).toFixed(1) + "%";
  const eta = document.getElementById("eta");
  eta.dataset.seconds = s.eta_s;
  eta.textContent = s.eta;
  document.getElementById("last").textContent = s.last ? `sweep ${s.last.sequence + 1}, ${s.last.direction} K ${s.last.stiffness} ${s.last.condition}` : "-";
  const host = document.getElementById("distributions");
  host.textContent = "";
  if (s.windows) { drawOffsetWindows(s, host); return; }
  for (const dir of s.directions) {
    const sec = document.createElement("section");
    sec.className = "wide";
    sec.innerHTML = `<h2>Prominence per stiffness and condition: ${dir}</h2>`;
    const svg = el("svg", { viewBox: "0 0 940 260", "data-direction": dir }, sec);
    host.appendChild(sec);
    const pts = s.points.filter((p) => p.direction === dir);
    const box = { l: 55, r: 930, t: 10, b: 215 };
    const nk = s.stiffnesses.length, nc = s.conditions.length;
    const x = scale(-0.5, nk - 0.5, box.l, box.r);
    const y = scale(0, Math.max(extent(pts.map((p) => p.prominence_n))[1], 0.1) * 1.05, box.b, box.t);
    s.stiffnesses.forEach((k, i) => {
      el("text", { x: x(i), y: box.b + 15, "text-anchor": "middle", class: "lbl" }, svg, String(k));
      if (i) el("line", { x1: x(i - 0.5), x2: x(i - 0.5), y1: box.t, y2: box.b, stroke: "#eee" }, svg);
    });
    const cells = {};
    for (const p of pts) {
      if (p.prominence_n === null) continue;
      const i = s.stiffnesses.indexOf(p.stiffness), c = s.conditions.indexOf(p.condition);
      const mid = ((c + 0.5) / nc - 0.5) * 0.8;
      const off = mid + ((p.sequence * 0.618) % 1 - 0.5) * 0.8 / nc * 0.6;
      el("circle", { cx: x(i + off), cy: y(p.prominence_n), r: 3, fill: COND_COLOR[p.condition] || "#000", opacity: 0.75, class: "point" }, svg);
      (cells[i + mid] = cells[i + mid] || { c: p.condition, v: [] }).v.push(p.prominence_n);
    }
    // the median of each cell with 3 or more sweeps
    for (const [pos, cell] of Object.entries(cells)) {
      if (cell.v.length < 3) continue;
      const v = cell.v.slice().sort((a, b) => a - b);
      const med = v.length % 2 ? v[(v.length - 1) / 2] : (v[v.length / 2 - 1] + v[v.length / 2]) / 2;
      const w = 0.8 / nc * 0.45;
      el("line", { x1: x(+pos - w), x2: x(+pos + w), y1: y(med), y2: y(med), stroke: COND_COLOR[cell.c] || "#000", "stroke-width": 2 }, svg);
    }
    axes(svg, null, y, box, "stiffness (Nm/rad); colour: condition; bar: median of 3 or more", "F (N)");
    s.conditions.forEach((c, j) => {
      el("circle", { cx: box.r - 60, cy: box.t + 10 + 14 * j, r: 4, fill: COND_COLOR[c] || "#000" }, svg);
      el("text", { x: box.r - 50, y: box.t + 14 + 14 * j, class: "lbl" }, svg, `${c} (${pts.filter((p) => p.condition === c).length})`);
    });
  }
}

// an offset campaign: the window's F at the nodule against the line's offset, per direction
function drawOffsetWindows(s, host) {
  for (const dir of s.directions) {
    const sec = document.createElement("section");
    sec.className = "wide";
    sec.innerHTML = `<h2>F at the nodule against the line's offset: ${dir}</h2>`;
    const svg = el("svg", { viewBox: "0 0 940 260", "data-direction": dir }, sec);
    host.appendChild(sec);
    const w = s.windows.filter((p) => p.direction === dir);
    const at = w.filter((p) => p.kind === 0), bg = w.filter((p) => p.kind === 2).map((p) => p.f_n);
    const box = { l: 55, r: 930, t: 10, b: 215 };
    const x = scale(...extent(at.map((p) => p.offset_mm).concat(dir === "lateral" ? [-24, 56] : [0, 24]), 0.03), box.l, box.r);
    const y = scale(0, Math.max(extent(w.map((p) => p.f_n))[1], 0.1) * 1.05, box.b, box.t);
    for (const p of at) {
      el("circle", { cx: x(p.offset_mm), cy: y(p.f_n), r: 3, fill: COND_COLOR[p.condition] || "#000", opacity: 0.75, class: "window" }, svg);
    }
    if (bg.length) {
      const v = bg.slice().sort((a, b) => a - b);
      const med = v.length % 2 ? v[(v.length - 1) / 2] : (v[v.length / 2 - 1] + v[v.length / 2]) / 2;
      el("line", { x1: box.l, x2: box.r, y1: y(med), y2: y(med), stroke: "#616161", "stroke-dasharray": "5 3", class: "background" }, svg);
    }
    axes(svg, x, y, box, `offset u (mm); colour: condition; dashed: median of the ${bg.length} background windows`, "F (N)");
  }
}

// P(nodule) from white (0) through amber to dark red (1)
function pColor(p) {
  const stops = [[0, [255, 255, 255]], [0.5, [255, 179, 0]], [1, [183, 28, 28]]];
  let i = 0;
  while (i < stops.length - 2 && p > stops[i + 1][0]) i++;
  const [a, ca] = stops[i], [b, cb] = stops[i + 1];
  const t = Math.min(Math.max((p - a) / (b - a), 0), 1);
  return "rgb(" + ca.map((c, j) => Math.round(c + t * (cb[j] - c))).join(",") + ")";
}

function drawSurvey(s) {
  const [x0, x1, y0, y1] = s.area_mm;
  document.getElementById("survey-area").textContent = `x ${x0} to ${x1} mm, y ${y0} to ${y1} mm`;
  const n = s.sweeps.length;
  const budget = s.budget_s === null ? "no budget" : `budget ${fmt(s.budget_s, 0)} s`;
  const last = s.sweeps.length ? s.sweeps[s.sweeps.length - 1] : null;
  const sum = document.getElementById("survey-summary");
  sum.dataset.sweeps = n; sum.dataset.rigTime = s.rig_time_s; sum.dataset.stopped = s.stopped || "";
  sum.textContent = `${n} sweeps; rig time ${fmt(s.rig_time_s, 0)} s (${budget})` +
    (last && last.undecided_cells !== null ? `; ${last.undecided_cells} cells undecided` : "") +
    `; ${s.found.length} nodule(s)` + (s.stopped ? `; stopped: ${s.stopped}` : "");
  const nb = document.querySelector("#nodules tbody");
  nb.textContent = "";
  s.found.forEach((f, i) => {
    const tr = document.createElement("tr");
    cell(tr, "nodule", String(i + 1));
    cell(tr, "x", f.x_mm, 1); cell(tr, "y", f.y_mm, 1); cell(tr, "depth", f.depth_mm, 2);
    cell(tr, "interval", `${fmt(f.interval_mm[0], 1)} to ${fmt(f.interval_mm[1], 1)}`);
    cell(tr, "p_nodule", f.p_nodule, 4);
    nb.appendChild(tr);
  });
  const tb = document.querySelector("#survey-sweeps tbody");
  tb.textContent = "";
  for (const r of s.sweeps) {
    const tr = document.createElement("tr");
    tr.dataset.sequence = r.sequence;
    cell(tr, "sweep", String(r.sweep)); cell(tr, "direction", r.direction);
    cell(tr, "offset", r.offset_mm, 1); cell(tr, "stiffness", r.stiffness_nm_per_rad, 2);
    cell(tr, "planned", r.planned_information_nats, 3); cell(tr, "info_gain", r.information_nats, 2);
    cell(tr, "undecided", r.undecided_cells, 0); cell(tr, "found", r.found, 0);
    cell(tr, "rig_time", r.rig_time_s, 0);
    tb.appendChild(tr);
  }
  const pick = document.getElementById("map-sweep");
  const n_map = s.map ? s.map.sweep : 0;
  pick.max = n_map; pick.min = Math.min(1, n_map);
  if (mapPick === null || mapPick > n_map) { mapPick = null; pick.value = n_map; drawMap(s, s.map); }
  else showPicked();
}

// the map after an earlier sweep (the slider), or null: follow the latest
let mapPick = null;
async function showPicked() {
  const s = latest, v = mapPick;
  try {
    const resp = await fetch("/api/survey_map?sweep=" + v);
    const m = await resp.json();
    if (resp.ok && latest === s && mapPick === v) drawMap(s, m);
  } catch (e) { /* the next poll draws again */ }
}
document.getElementById("map-sweep").addEventListener("input", (ev) => {
  if (!latest || latest.kind !== "survey") return;
  const v = +ev.target.value;
  if (latest.map && v >= latest.map.sweep) { mapPick = null; drawMap(latest, latest.map); }
  else { mapPick = v; showPicked(); }
});

function drawMap(s, m) {
  const svg = clear(document.getElementById("pmap"));
  const title = document.getElementById("map-title");
  const [x0, x1, y0, y1] = s.area_mm;
  const c = s.cell_mm || 2;
  const box = { l: 55, r: 840, t: 10, b: 480 };
  // equal scales in x and y over the area's cells
  let xa = x0 - c / 2, xb = x1 + c / 2, ya = y0 - c / 2, yb = y1 + c / 2;
  const k = Math.min((box.r - box.l) / (xb - xa), (box.b - box.t) / (yb - ya));
  box.r = box.l + k * (xb - xa); box.t = box.b - k * (yb - ya);
  const x = scale(xa, xb, box.l, box.r), y = scale(ya, yb, box.b, box.t);
  if (m) {
    title.textContent = `after sweep ${m.sweep}` + (s.map && s.map.sweep !== m.sweep ? ` (of ${s.map.sweep})` : "");
    title.dataset.sweep = m.sweep;
    const g = el("g", { class: "cells" }, svg);
    m.p.forEach((row, i) => row.forEach((p, j) => {
      const cx = m.x_mm[j], cy = m.y_mm[i];
      el("rect", { x: x(cx - c / 2), y: y(cy + c / 2), width: k * c + 0.3, height: k * c + 0.3,
        fill: pColor(p), "data-p": String(p), "data-i": i, "data-j": j }, g);
    }));
  } else {
    title.textContent = s.map_error ? `(no map: ${s.map_error})` : "(no sweep yet)";
    title.dataset.sweep = 0;
    el("rect", { x: box.l, y: box.t, width: box.r - box.l, height: box.b - box.t, fill: "#fafafa", stroke: "#ddd" }, svg);
  }
  // the swept lines (tip edge), clipped to the area; the last one highlighted
  const clip = el("clipPath", { id: "area-clip" }, svg);
  el("rect", { x: box.l, y: box.t, width: box.r - box.l, height: box.b - box.t }, clip);
  const lg = el("g", { "clip-path": "url(#area-clip)" }, svg);
  // every sweep so far, or those up to an earlier map's (the slider)
  const picked = Boolean(m && s.map && m.sweep !== s.map.sweep);
  const shown = picked ? s.sweeps.filter((r) => r.sequence <= m.sequence) : s.sweeps;
  shown.forEach((r, i) => {
    const lastOne = i === shown.length - 1;
    el("line", { x1: x(r.start_mm[0]), y1: y(r.start_mm[1]), x2: x(r.end_mm[0]), y2: y(r.end_mm[1]),
      stroke: lastOne ? "#000" : DIR_COLOR[r.direction], "stroke-width": lastOne ? 3.5 : 1.5,
      opacity: lastOne ? 1 : 0.6, class: lastOne ? "swept last" : "swept", "data-sequence": r.sequence }, lg);
  });
  // the simulated rig's nodules, where its description (in the log header) names them
  const rig = s.rig || {};
  for (const n of (rig.phantom || []).filter((n) => n && n.x_mm !== undefined)) {
    el("circle", { cx: x(n.x_mm), cy: y(n.y_mm), r: 8 * k, fill: "none", stroke: "#2e7d32", "stroke-dasharray": "4 3", class: "nodule" }, lg);
  }
  const found = picked && m.found ? m.found : s.found;
  found.forEach((f, i) => {
    el("circle", { cx: x(f.x_mm), cy: y(f.y_mm), r: 8 * k, fill: "none", stroke: "#1b5e20", "stroke-width": 2, class: "found" }, svg);
    el("text", { x: x(f.x_mm) + 8 * k + 3, y: y(f.y_mm) + 4, class: "lbl" }, svg,
      `${i + 1}: ${fmt(f.depth_mm, 1)} mm (${fmt(f.interval_mm[0], 1)}-${fmt(f.interval_mm[1], 1)})`);
  });
  axes(svg, x, y, box, "x (mm); lines: the sweeps' tip edge (black: the last); circles: nodules found (16 mm)" +
    ((rig.phantom || []).length ? "; dashed: simulated nodules" : ""), "y (mm)");
  // colour bar
  const bx = box.r + 30, bw = 16;
  for (let t = 0; t < 50; t++) {
    const p = t / 49;
    el("rect", { x: bx, y: y(ya) - (p * (box.b - box.t)) - (box.b - box.t) / 50, width: bw, height: (box.b - box.t) / 49 + 0.5, fill: pColor(p) }, svg);
  }
  for (const p of [0, 0.5, 1]) el("text", { x: bx + bw + 4, y: box.b - p * (box.b - box.t) + 4, class: "lbl" }, svg, String(p));
  el("text", { x: bx - 6, y: box.b + 18, class: "lbl" }, svg, "P(nodule)");
}

async function poll() {
  try {
    const resp = await fetch("/api/state?since=" + encodeURIComponent(version));
    const s = await resp.json();
    if (!resp.ok) {
      const er = document.getElementById("error");
      er.hidden = false;
      er.textContent = "the server cannot give the log's state: " + s.error;
    } else if (!s.unchanged && s.key !== version) {
      version = s.key;
      latest = s;
      document.body.dataset.version = s.version;
      if (s.kind === "waiting") {
        document.getElementById("status").textContent = "waiting for the log";
      } else {
        drawStatus(s);
        document.getElementById("session").hidden = s.kind !== "session";
        document.getElementById("calibration").hidden = s.kind !== "calibration";
        document.getElementById("survey").hidden = s.kind !== "survey";
        if (s.kind === "session") {
          drawTable(s); drawHeat(s); drawPd(s); drawKlk(s); drawPlan(s);
          maybeTactile(s).catch(() => {});
        } else if (s.kind === "survey") {
          drawSurvey(s);
        } else {
          drawCalibration(s);
        }
      }
    }
    maybeSignal();
    document.body.dataset.polled = "1";
  } catch (e) {
    const st = document.getElementById("status");
    st.dataset.state = "offline";
    st.textContent = "server not answering (" + e + ")";
    version = "";  // draw everything again once it answers
  }
  setTimeout(poll, POLL_MS);
}
poll();
