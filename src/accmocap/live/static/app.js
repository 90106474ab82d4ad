// accmocap live view: its own forward kinematics of the received joint angles, drawn on a canvas.
// No libraries, no network access beyond this page's own server.
// Conventions (docs/conventions.md): world y up, x forward, z to the right; R_parent_segment =
// R_v1(q1) R_v2(q2) ... F about moving axes (v: each axis as a unit vector in the parent frame, F the
// joint's fixed frame rotation); a segment's frame sits at its joint centre.
"use strict";

const state = {
  model: null, frames: 0, lastFrame: null, history: [], windowS: 10,
  yaw: -0.6, pitch: 0.25, zoom: 1.0, ended: false, summary: null,
};
window.accmocap = state;

const FLAG_NAMES = {1: "singular", 2: "ambiguous", 4: "out_of_limits", 8: "unit_excluded", 16: "no_data", 32: "motion"};
const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"];

// ------------------------------------------------------------------ 3x3 matrices (row-major arrays of 9)
function matMul(a, b) {
  const r = new Array(9);
  for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) {
    r[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
  }
  return r;
}
function matVec(a, v) {
  return [a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
          a[6] * v[0] + a[7] * v[1] + a[8] * v[2]];
}
function axisRot(axis, q) {
  const c = Math.cos(q), s = Math.sin(q);
  if (axis === "x") return [1, 0, 0, 0, c, -s, 0, s, c];
  if (axis === "y") return [c, 0, s, 0, 1, 0, -s, 0, c];
  return [c, -s, 0, s, c, 0, 0, 0, 1];
}
const EYE = [1, 0, 0, 0, 1, 0, 0, 0, 1];
// rotation by q about the unit vector v (Rodrigues), row-major
function vecRot(v, q) {
  const c = Math.cos(q), s = Math.sin(q), t = 1 - c, x = v[0], y = v[1], z = v[2];
  return [c + t * x * x, t * x * y - s * z, t * x * z + s * y,
          t * x * y + s * z, c + t * y * y, t * y * z - s * x,
          t * x * z - s * y, t * y * z + s * x, c + t * z * z];
}

// Forward kinematics: q (radians, model DOF order; null drawn as 0) -> segment origins and unit positions (world, m)
function forwardKinematics(model, q) {
  const seg = {};
  for (const j of model.joints) {
    let Rp = EYE, pp = [0, 0, 0];
    if (j.parent !== "world") { Rp = seg[j.parent].R; pp = seg[j.parent].p; }
    let R = Rp;
    for (let k = 0; k < j.ndof; k++) {
      const v = q[j.dof_offset + k], qk = v === null || v === undefined ? 0 : v;
      // about the axis as a vector in the parent frame (a joint given with vector axes has letters that
      // name its own axes frame, not the parent's); letters only from a server that sends no vectors
      R = matMul(R, j.axis_vectors ? vecRot(j.axis_vectors[k], qk) : axisRot(j.axes[k], qk));
    }
    if (j.frame_rotation) R = matMul(R, j.frame_rotation);
    const o = matVec(Rp, j.origin);
    seg[j.segment] = {R: R, p: [pp[0] + o[0], pp[1] + o[1], pp[2] + o[2]]};
  }
  const units = {};
  for (const u of model.units) {
    const s = seg[u.segment], d = matVec(s.R, u.position);
    units[u.name] = [s.p[0] + d[0], s.p[1] + d[1], s.p[2] + d[2]];
  }
  const positions = {};
  for (const k in seg) positions[k] = seg[k].p;
  return {positions: positions, units: units, R: seg};
}

// ------------------------------------------------------------------ drawing the figure
const fig = document.getElementById("figure");
const fctx = fig.getContext("2d");

function project(p, centre, scale) {
  // turn the world about y (yaw), then about the camera's x (pitch); orthographic view along -x_cam
  const cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
  const x = p[0] - centre[0], y = p[1] - centre[1], z = p[2] - centre[2];
  const x1 = cy * x + sy * z, z1 = -sy * x + cy * z;      // about y
  const y2 = cp * y - sp * x1, x2 = sp * y + cp * x1;      // about the horizontal screen axis
  return [fig.width / 2 + scale * z1, fig.height / 2 - scale * y2, x2];
}

function segmentEnds(model) {
  // for each segment: the child joint centres it carries, or (a leaf) its farthest unit
  const ends = {};
  for (const j of model.joints) ends[j.segment] = {children: [], tip: null};
  for (const j of model.joints) if (j.parent !== "world") ends[j.parent].children.push(j.segment);
  for (const u of model.units) {
    const e = ends[u.segment], d = Math.hypot(u.position[0], u.position[1], u.position[2]);
    if (!e.tip || d > e.tip.d) e.tip = {d: d, name: u.name};
  }
  return ends;
}

function drawFigure() {
  const model = state.model, fr = state.lastFrame;
  fctx.clearRect(0, 0, fig.width, fig.height);
  if (!model || !fr) return;
  const fk = fr.fk, ends = state.ends;
  const lo = state.box.lo, hi = state.box.hi;
  const centre = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
  const size = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2], 0.3);
  const scale = state.zoom * 0.75 * Math.min(fig.width, fig.height) / size;
  // ground grid (world x-z plane through the lowest point)
  fctx.strokeStyle = "#e4e4e4"; fctx.lineWidth = 1;
  for (let k = -5; k <= 5; k++) {
    const a = project([centre[0] + k * size / 5, lo[1], centre[2] - size], centre, scale);
    const b = project([centre[0] + k * size / 5, lo[1], centre[2] + size], centre, scale);
    const c = project([centre[0] - size, lo[1], centre[2] + k * size / 5], centre, scale);
    const d = project([centre[0] + size, lo[1], centre[2] + k * size / 5], centre, scale);
    fctx.beginPath(); fctx.moveTo(a[0], a[1]); fctx.lineTo(b[0], b[1]); fctx.moveTo(c[0], c[1]); fctx.lineTo(d[0], d[1]); fctx.stroke();
  }
  // world axes at the root
  const root = model.joints[0];
  const o = fk.positions[root.segment];
  [[1, 0, 0, "#d62728", "x"], [0, 1, 0, "#2ca02c", "y"], [0, 0, 1, "#1f77b4", "z"]].forEach(([ax, ay, az, col, lab]) => {
    const a = project(o, centre, scale), b = project([o[0] + 0.1 * ax, o[1] + 0.1 * ay, o[2] + 0.1 * az], centre, scale);
    fctx.strokeStyle = col; fctx.lineWidth = 1; fctx.beginPath(); fctx.moveTo(a[0], a[1]); fctx.lineTo(b[0], b[1]); fctx.stroke();
    fctx.fillStyle = col; fctx.fillText(lab, b[0] + 2, b[1]);
  });
  // segments
  fctx.lineCap = "round";
  for (const j of model.joints) {
    const e = ends[j.segment], a = project(fk.positions[j.segment], centre, scale);
    fctx.strokeStyle = "#26323d"; fctx.lineWidth = 5;
    const targets = e.children.map(c => fk.positions[c]);
    if (!targets.length && e.tip) targets.push(fk.units[e.tip.name]);
    for (const t of targets) { const b = project(t, centre, scale); fctx.beginPath(); fctx.moveTo(a[0], a[1]); fctx.lineTo(b[0], b[1]); fctx.stroke(); }
  }
  // units
  fctx.fillStyle = "#ff7f0e";
  for (const u of model.units) { const p = project(fk.units[u.name], centre, scale); fctx.fillRect(p[0] - 3, p[1] - 3, 6, 6); }
  // joints: ring radius from the joint's largest sd (deg), red when flagged
  model.joints.forEach((j, ji) => {
    const p = project(fk.positions[j.segment], centre, scale);
    let sdMax = null;
    if (fr.sd) for (let k = 0; k < j.ndof; k++) { const s = fr.sd[j.dof_offset + k]; if (s !== null) sdMax = Math.max(sdMax || 0, s); }
    const flagged = fr.flags && (fr.flags[ji] & ~8) !== 0;
    fctx.fillStyle = flagged ? "#d62728" : "#2ca02c";
    fctx.beginPath(); fctx.arc(p[0], p[1], 4, 0, 2 * Math.PI); fctx.fill();
    if (sdMax !== null) {
      fctx.strokeStyle = "rgba(214,39,40,0.6)"; fctx.lineWidth = 1.5;
      fctx.beginPath(); fctx.arc(p[0], p[1], 5 + 2 * sdMax * 180 / Math.PI, 0, 2 * Math.PI); fctx.stroke();
    }
  });
}

// ------------------------------------------------------------------ traces
const tr = document.getElementById("traces");
const tctx = tr.getContext("2d");

function drawTraces() {
  const model = state.model, h = state.history;
  tctx.clearRect(0, 0, tr.width, tr.height);
  if (!model || !h.length) return;
  const t1 = h[h.length - 1].t, t0 = t1 - state.windowS;
  let lo = Infinity, hi = -Infinity;
  for (const r of h) for (const v of r.q) if (v !== null) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  if (!isFinite(lo)) { lo = -1; hi = 1; }
  lo = lo * 180 / Math.PI - 10; hi = hi * 180 / Math.PI + 10;
  const X = t => 40 + (tr.width - 50) * (t - t0) / state.windowS;
  const Y = v => tr.height - 20 - (tr.height - 30) * (v - lo) / (hi - lo);
  tctx.strokeStyle = "#ddd"; tctx.fillStyle = "#666"; tctx.lineWidth = 1; tctx.font = "11px sans-serif";
  const step = Math.max(10, Math.ceil((hi - lo) / 6 / 10) * 10);
  for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) {
    tctx.beginPath(); tctx.moveTo(40, Y(v)); tctx.lineTo(tr.width - 10, Y(v)); tctx.stroke(); tctx.fillText(String(v), 4, Y(v) + 4);
  }
  tctx.fillStyle = "#666";
  tctx.fillText(`t = ${t0.toFixed(1)} s`, 40, tr.height - 5);
  tctx.fillText(`${t1.toFixed(1)} s`, tr.width - 50, tr.height - 5);
  model.dof_names.forEach((name, d) => {
    const col = COLORS[d % COLORS.length];
    // uncertainty band
    if (h.some(r => r.sd && r.sd[d] !== null)) {
      tctx.fillStyle = col + "33"; tctx.beginPath();
      const up = [], dn = [];
      for (const r of h) if (r.q[d] !== null && r.sd && r.sd[d] !== null) {
        up.push([X(r.t), Y((r.q[d] + r.sd[d]) * 180 / Math.PI)]); dn.push([X(r.t), Y((r.q[d] - r.sd[d]) * 180 / Math.PI)]);
      }
      if (up.length) {
        tctx.moveTo(up[0][0], up[0][1]); for (const p of up) tctx.lineTo(p[0], p[1]);
        for (let i = dn.length - 1; i >= 0; i--) tctx.lineTo(dn[i][0], dn[i][1]);
        tctx.closePath(); tctx.fill();
      }
    }
    tctx.strokeStyle = col; tctx.lineWidth = 1.5; tctx.beginPath();
    let pen = false;
    for (const r of h) {
      if (r.q[d] === null) { pen = false; continue; }
      const x = X(r.t), y = Y(r.q[d] * 180 / Math.PI);
      if (pen) tctx.lineTo(x, y); else tctx.moveTo(x, y);
      pen = true;
    }
    tctx.stroke();
  });
}

function buildLegend() {
  const el = document.getElementById("trace-legend");
  el.innerHTML = "";
  state.model.dof_names.forEach((n, d) => {
    const s = document.createElement("span"); s.textContent = "\u25A0 " + n; s.style.color = COLORS[d % COLORS.length]; el.appendChild(s);
  });
  const body = document.querySelector("#joints tbody");
  body.innerHTML = "";
  for (const n of state.model.dof_names) {
    const row = document.createElement("tr"); row.dataset.dof = n;
    row.innerHTML = `<td>${n}</td><td class="q"></td><td class="sd"></td><td class="fl"></td>`;
    body.appendChild(row);
  }
}

function flagText(bits) {
  const out = [];
  for (const b in FLAG_NAMES) if (bits & b) out.push(FLAG_NAMES[b]);
  return out.join(" ");
}

function updateTable() {
  const fr = state.lastFrame, model = state.model;
  if (!fr || !model) return;
  const rows = document.querySelectorAll("#joints tbody tr");
  model.joints.forEach((j, ji) => {
    for (let k = 0; k < j.ndof; k++) {
      const d = j.dof_offset + k, row = rows[d];
      const q = fr.q[d], sd = fr.sd ? fr.sd[d] : null;
      row.querySelector(".q").textContent = q === null ? "not observable" : (q * 180 / Math.PI).toFixed(1);
      row.querySelector(".sd").textContent = sd === null ? (fr.sd ? "-" : "n/a") : (sd * 180 / Math.PI).toFixed(2);
      const bits = fr.flags ? fr.flags[ji] : 0;
      row.querySelector(".fl").textContent = flagText(bits);
      row.classList.toggle("flagged", (bits & ~8) !== 0);
    }
  });
}

// ------------------------------------------------------------------ data
function onFrames(msg) {
  for (const r of msg.rows) {
    state.frames += 1;
    state.history.push(r);
  }
  const t1 = state.history.length ? state.history[state.history.length - 1].t : 0;
  while (state.history.length && state.history[0].t < t1 - state.windowS) state.history.shift();
  const last = msg.rows[msg.rows.length - 1];
  if (last) {
    const fk = forwardKinematics(state.model, last.q);
    state.lastFrame = {i: last.i, t: last.t, q: last.q, sd: last.sd, flags: last.flags,
                       positions: fk.positions, units: fk.units, fk: fk};
    // the view frames every point seen so far (steady, not re-centred every frame)
    const b = state.box || (state.box = {lo: [Infinity, Infinity, Infinity], hi: [-Infinity, -Infinity, -Infinity]});
    for (const p of Object.values(fk.positions).concat(Object.values(fk.units))) {
      for (let i = 0; i < 3; i++) { b.lo[i] = Math.min(b.lo[i], p[i]); b.hi[i] = Math.max(b.hi[i], p[i]); }
    }
    document.body.dataset.frames = String(state.frames);
  }
  if (msg.stats) state.stats = msg.stats;
}

function render() {
  drawFigure();
  drawTraces();
  updateTable();
  const s = state.stats || {};
  const st = document.getElementById("stats");
  st.textContent = `frames received ${state.frames}` + (state.lastFrame ? `, t = ${state.lastFrame.t.toFixed(3)} s` : "") +
    (s.frames_out !== undefined ? `; stream: ${s.frames_out} out, ${s.dropped} dropped, ${s.missed} lost, ${s.malformed} malformed, ${(s.rate_hz || 0).toFixed(0)} frames/s` : "") +
    (state.summary ? "\n" + state.summary : "");
  requestAnimationFrame(render);
}

function connect() {
  const status = document.getElementById("status");
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { status.textContent = "live"; status.dataset.state = "live"; state.connected = true; };
  ws.onmessage = ev => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      state.model = msg.model; state.ends = segmentEnds(msg.model);
      document.getElementById("model-name").textContent = `${msg.model.name}` + (msg.model.method ? ` (method ${msg.model.method})` : "");
      buildLegend();
    } else if (msg.type === "frames" && state.model) {
      onFrames(msg);
    } else if (msg.type === "end") {
      state.ended = true; state.summary = msg.summary; status.textContent = "stream ended"; status.dataset.state = "ended";
    }
  };
  ws.onclose = () => { state.connected = false; if (!state.ended) { status.textContent = "disconnected"; status.dataset.state = "closed"; } };
}

// mouse: drag to turn, wheel to zoom
let drag = null;
fig.addEventListener("mousedown", e => { drag = [e.clientX, e.clientY]; });
window.addEventListener("mouseup", () => { drag = null; });
window.addEventListener("mousemove", e => {
  if (!drag) return;
  state.yaw += (e.clientX - drag[0]) * 0.01; state.pitch += (e.clientY - drag[1]) * 0.01;
  state.pitch = Math.max(-1.5, Math.min(1.5, state.pitch)); drag = [e.clientX, e.clientY];
});
fig.addEventListener("wheel", e => { e.preventDefault(); state.zoom *= e.deltaY > 0 ? 0.9 : 1.1; }, {passive: false});

state.forwardKinematics = forwardKinematics;
connect();
requestAnimationFrame(render);
