"""The operator's web page (one self-contained HTML document, no external resources).

It polls ``GET /api/status`` a few times a second and draws: the state and any pause reason,
fault or warning; the current operation; the chosen box and the predicted s of every box; the
box fill levels; a live plot of s over the last minute; a live top view of the cell (SVG, from
the status's ``layout``): the robot base, the pick point, the boxes filled to their level, the
TCP, the operator with the safety distances around them, the chosen box outlined; scaled to the
cell's extent (every area with the outer safety ring around it), boxes drawn smaller where they
stand closer than their size, each label placed where it covers no other label or mark. Its
buttons send
``POST /api/button {"button": name}``: one per operator operation (from the status), and
start, pause, resume/ack, finish, stop, boxes replaced. A policy/model form sends
``POST /api/policy``. With a model registry (runtime/learning/learner.py) a card shows the
running model, the candidate in training with its progress, and the last decision (promoted,
rejected, failed) and why; its buttons send ``POST /api/retrain`` and ``POST /api/rollback``.
With a field trial (`hrc-cell run --trial A,B`, runtime/fieldtrial/live.py) a card shows the
two arms, the tasks done per arm, the estimate of mean(A) - mean(B) with its always-valid
interval drawn against the margin, and the verdict with the policy that runs since.
In a real-time session a line under the warnings gives each process's CPU use and time waited
for a core, and names the one short of CPU (runtime/controller/cpuwatch.py).
A token given in the page address (``/?token=...``) is sent with every request as the
``X-HRC-Token`` header.
"""

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>hrc-cell</title>
<style>
 body { font-family: system-ui, sans-serif; margin: 1em; background: #f4f4f4; color: #222; }
 h1 { font-size: 1.3em; margin: 0 0 .5em 0; }
 .row { display: flex; flex-wrap: wrap; gap: 1em; }
 .card { background: #fff; border-radius: 6px; padding: .8em 1em; box-shadow: 0 1px 3px #0002; }
 #state { font-size: 2em; font-weight: bold; }
 .paused { color: #b60; } .faulted { color: #c00; } .stopped { color: #666; }
 button { font-size: 1.1em; padding: .6em 1em; margin: .2em; border-radius: 5px;
          border: 1px solid #888; background: #eee; cursor: pointer; }
 button.op { background: #dfe9ff; min-width: 8em; } button.op.current { background: #7aa2ff; }
 button#btn-stop { background: #fcc; } button#btn-pause { background: #ffe2b0; }
 table { border-collapse: collapse; } td, th { padding: .2em .6em; text-align: right; }
 tr.chosen td { font-weight: bold; background: #e6ffe6; }
 #warnings div, #cpu.warning { color: #a40; } #cpu { font-size: .85em; color: #555; }
 #fault { color: #c00; white-space: pre-wrap; }
 #message { min-height: 1.2em; color: #555; }
 canvas { background: #fff; border: 1px solid #ccc; }
 #topview { background: #fafafa; border: 1px solid #ccc; }
 #topview .chosen { stroke: #e6b800; stroke-width: 4; }
 #topview text { font-size: 11px; fill: #333; }
</style></head>
<body>
<h1>hrc-cell &mdash; <span id="cell"></span></h1>
<div class="row">
 <div class="card">
  <div id="state">&hellip;</div>
  <div>s = <span id="s">-</span> &nbsp; t = <span id="t">-</span> s</div>
  <div>operation: <b id="op">-</b> &nbsp; box: <b id="box">-</b></div>
  <div>tasks: <span id="tasks">0</span> &nbsp; policy: <span id="policy">-</span>
       (<span id="mode">-</span>) <span id="staged"></span></div>
  <div>model fit: <span id="fit">-</span></div>
  <div id="reasons"></div>
  <div id="fault"></div>
  <div id="warnings"></div>
  <div id="cpu" title="per process: CPU use (% of a core) and time waited for a core"></div>
 </div>
 <div class="card">
  <div>Operations (press when you start one):</div>
  <div id="ops"></div>
  <div>
   <button id="btn-start" data-button="start">Start</button>
   <button id="btn-pause" data-button="pause">Pause</button>
   <button id="btn-resume" data-button="resume">Resume / Ack</button>
   <button id="btn-finish" data-button="finish">Finish shift</button>
   <button id="btn-stop" data-button="stop">Stop</button>
   <button id="btn-boxes" data-button="boxes_replaced">Boxes replaced</button>
  </div>
  <div id="message"></div>
 </div>
</div>
<div class="row" style="margin-top:1em">
 <div class="card">
  <div>Speed scaling s (last minute)</div>
  <canvas id="plot" width="560" height="180"></canvas>
 </div>
 <div class="card">
  <table id="preds"><thead><tr><th>box</th><th id="pred-head">predicted s</th><th>fill</th>
   </tr></thead>
   <tbody></tbody></table>
 </div>
 <div class="card" id="learning-card">
  <div>Model: <b id="model-running">-</b> <span id="model-staged"></span></div>
  <div>Training: <span id="model-job">none</span></div>
  <progress id="model-progress" max="1" value="0" style="display:none"></progress>
  <div>Last decision: <span id="model-last">-</span></div>
  <div id="model-trial"></div>
  <div id="model-explore"></div>
  <button id="btn-retrain">Retrain now</button>
  <button id="btn-rollback">Roll back</button>
 </div>
 <div class="card" id="trial-card" style="display:none">
  <div>Field trial: <b id="trial-arms">-</b></div>
  <div id="trial-tasks">-</div>
  <div id="trial-estimate">-</div>
  <svg id="trial-bar" width="420" height="40" viewBox="0 0 420 40"></svg>
  <div id="trial-verdict"></div>
 </div>
 <div class="card">
  <div>Cell from above (robot base frame; rings: safety distances)</div>
  <svg id="topview" width="560" height="420" viewBox="0 0 560 420"></svg>
 </div>
 <div class="card">
  <div>Switch policy at the next task:</div>
  <select id="policy-name">
   <option>random</option><option>round-robin</option><option>reactive</option>
   <option>greedy</option><option>monte-carlo</option><option>monte-carlo-fresh</option>
   <option>monte-carlo-ops</option></select>
  <input id="model-dir" placeholder="model directory" size="24">
  <button id="btn-policy">Switch</button>
 </div>
</div>
<script>
const token = new URLSearchParams(location.search).get("token") || "";
const hdrs = {"Content-Type": "application/json"};
if (token) hdrs["X-HRC-Token"] = token;
let opsBuilt = false;
function msg(t) { document.getElementById("message").textContent = t; }
async function post(path, body) {
  try {
    const r = await fetch(path, {method: "POST", headers: hdrs, body: JSON.stringify(body)});
    const j = await r.json();
    msg(r.ok ? (j.message || "ok") : ("error: " + (j.error || r.status)));
  } catch (e) { msg("error: " + e); }
}
function press(name) { post("/api/button", {button: name}); }
document.querySelectorAll("button[data-button]").forEach(
  b => b.addEventListener("click", () => press(b.dataset.button)));
document.getElementById("btn-retrain").addEventListener("click", () => post("/api/retrain", {}));
document.getElementById("btn-rollback").addEventListener("click",
  () => post("/api/rollback", {}));
function renderFieldTrial(t) {  // runtime/fieldtrial/live.py: the running estimate
  const card = document.getElementById("trial-card");
  card.style.display = t ? "" : "none";
  if (!t) return;
  const f = (v) => (v === null || v === undefined) ? "-" : (v >= 0 ? "+" : "") + v.toFixed(2);
  document.getElementById("trial-arms").textContent =
    t.arms.A + " (A) against " + t.arms.B + " (B), trial " + t.trial_id;
  document.getElementById("trial-tasks").textContent = "tasks " + t.tasks + " of at most "
    + t.max_tasks + " (A " + t.tasks_a + ", B " + t.tasks_b + "; not counted " + t.excluded
    + ")" + (t.running ? ", next: " + t.next_arm : "");
  document.getElementById("trial-estimate").textContent = "mean(A) - mean(B) = "
    + f(t.diff_s) + " s, interval [" + f(t.lo_s) + ", " + f(t.hi_s) + "] s (margin "
    + t.margin_s + " s, alpha " + t.alpha + ")";
  document.getElementById("trial-verdict").textContent = t.running ? "running"
    : "verdict: " + t.verdict + ", running " + t.winner_policy + " (" + t.text + ")";
  const svg = document.getElementById("trial-bar"), span = Math.max(3 * t.margin_s,
    Math.abs(t.lo_s || 0), Math.abs(t.hi_s || 0)), px = (v) => 210 + 200 * v / span;
  const lo = t.lo_s === null ? -span : t.lo_s, hi = t.hi_s === null ? span : t.hi_s;
  svg.innerHTML = '<rect x="' + px(-t.margin_s) + '" y="5" height="30" width="'
    + (px(t.margin_s) - px(-t.margin_s)) + '" fill="#dfd"/>'
    + '<line x1="210" x2="210" y1="0" y2="40" stroke="#888"/>'
    + '<line x1="' + px(lo) + '" x2="' + px(hi) + '" y1="20" y2="20" stroke="#036" '
    + 'stroke-width="4"/>' + (t.diff_s === null ? "" : '<circle cx="' + px(t.diff_s)
    + '" cy="20" r="5" fill="#036"/>');
}
function renderLearning(l, x, snap_trial) {
  const run = document.getElementById("model-running");
  if (!l) {
    run.textContent = "no registry";
    document.getElementById("btn-retrain").disabled = true;
    document.getElementById("btn-rollback").disabled = true;
  } else {
    run.textContent = l.running + (l.running_parent ? " (from " + l.running_parent + ")" : "");
    document.getElementById("model-staged").textContent = l.staged ? "next: " + l.staged : "";
    const j = l.job, bar = document.getElementById("model-progress");
    document.getElementById("model-job").textContent = j
      ? j.id + " (" + j.reason + ", " + j.by + "): " + j.stage
        + (j.total ? " " + j.done + "/" + j.total + " " + j.unit : "") + ", " + j.wall_s + " s"
      : (l.pending ? "asked for (" + l.pending + ")" : "none");
    bar.style.display = j ? "" : "none"; bar.value = j ? j.fraction : 0;
    document.getElementById("model-last").textContent = l.last
      ? l.last.model + " " + l.last.verdict + ": " + l.last.why : "-";
  }
  const t = snap_trial;
  document.getElementById("model-trial").textContent = t
    ? "Trial of " + t.model + " against the model it replaced: " + (t.result
      ? t.result.verdict + " (" + t.result.ratio + "x its squared error over "
        + t.places + " places)"
      : t.places + "/" + t.of + " place motions") : "";
  document.getElementById("model-explore").textContent = x && x.epsilon > 0
    ? "exploring " + x.explored + " of " + x.decisions + " decisions (at most "
      + Math.round(x.max_fraction * 100) + "%)" : "";
}
document.getElementById("btn-policy").addEventListener("click", () => post("/api/policy", {
  policy: document.getElementById("policy-name").value,
  model: document.getElementById("model-dir").value || null}));
function buildOps(ops) {
  const div = document.getElementById("ops");
  for (const o of ops) {
    const b = document.createElement("button");
    b.className = "op"; b.textContent = o.name; b.dataset.button = o.button;
    b.id = "op-" + o.name;
    b.addEventListener("click", () => press(o.button));
    div.appendChild(b);
  }
  opsBuilt = true;
}
function plot(h) {
  const c = document.getElementById("plot"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  g.strokeStyle = "#ddd";
  for (const y of [0, .25, .5, .75, 1]) {
    const py = c.height - 10 - y * (c.height - 20);
    g.beginPath(); g.moveTo(30, py); g.lineTo(c.width, py); g.stroke();
    g.fillStyle = "#888"; g.fillText(y.toFixed(2), 2, py + 3);
  }
  if (!h || h.t_s.length < 2) return;
  const t1 = h.t_s[h.t_s.length - 1], t0 = t1 - 60;
  g.strokeStyle = "#2a6"; g.lineWidth = 2; g.beginPath();
  h.t_s.forEach((t, i) => {
    const x = 30 + (t - t0) / 60 * (c.width - 30);
    const y = c.height - 10 - h.s[i] * (c.height - 20);
    if (i === 0) g.moveTo(x, y); else g.lineTo(x, y);
  });
  g.stroke();
}
const SVG = "http://www.w3.org/2000/svg";
let tv = null;  // the top view's world-to-pixel map, built from the layout once
function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  parent.appendChild(e); return e;
}
function overlap(a, b) {  // the area two rectangles {x, y, w, h} share
  const w = Math.min(a.x + a.w, b.x + b.w) - Math.max(a.x, b.x);
  const h = Math.min(a.y + a.h, b.y + b.h) - Math.max(a.y, b.y);
  return w > 0 && h > 0 ? w * h : 0;
}
function placeLabel(svg, text, at, avoid, W, H) {
  // a label beside the rectangle ``at``: the first of the places around it (right, left,
  // above, below, the corners, then farther out) that overlaps nothing placed, else the one
  // that overlaps least; kept inside the frame
  const t = el("text", {x: 0, y: 0, class: "tv-label"}, svg);
  t.textContent = text;
  const b = t.getBBox(), w = b.width, h = b.height, top = b.y;  // top: above the baseline
  let best = null;
  for (const gap of [3, 10, 20]) {
    const cx = at.x + at.w / 2 - w / 2, cy = at.y + at.h / 2 - h / 2;
    const places = [[at.x + at.w + gap, cy], [at.x - gap - w, cy], [cx, at.y - gap - h],
                    [cx, at.y + at.h + gap], [at.x + at.w + gap, at.y - gap - h],
                    [at.x - gap - w, at.y - gap - h], [at.x + at.w + gap, at.y + at.h + gap],
                    [at.x - gap - w, at.y + at.h + gap]];
    for (const [x0, y0] of places) {
      const r = {x: Math.max(1, Math.min(W - w - 1, x0)),
                 y: Math.max(1, Math.min(H - h - 1, y0)), w, h};
      const cost = avoid.reduce((c, a) => c + overlap(r, a), 0);
      if (best === null || cost < best.cost) best = {r, cost};
      if (cost === 0) break;
    }
    if (best.cost === 0) break;
  }
  t.setAttribute("x", best.r.x); t.setAttribute("y", best.r.y - top);
  avoid.push(best.r);
  return t;
}
function buildTopView(L) {
  // the cell's extent: the base, the pick point, the boxes, and each area with the outer
  // safety ring around it (the rings follow the operator, who works at the areas)
  const svg = document.getElementById("topview");
  const W = +svg.getAttribute("width"), H = +svg.getAttribute("height"), pad = 0.15;
  const ring = Math.max(0, ...(L.safety_distances_m || []));
  const bw0 = 0.30, bh0 = 0.22;  // a box as drawn, shrunk below when boxes stand closer
  let shrink = 1;
  for (const a of L.boxes) for (const b of L.boxes) if (a !== b) {
    const dx = Math.abs(a.position_m[0] - b.position_m[0]);
    const dy = Math.abs(a.position_m[1] - b.position_m[1]);
    shrink = Math.min(shrink, 0.8 * Math.max(dx / bw0, dy / bh0));
  }
  const bwm = bw0 * shrink, bhm = bh0 * shrink;
  const ext = [[L.robot_base_m, 0.1], [L.pick_m, 0.1],
               ...L.boxes.map(b => [b.position_m, Math.max(bwm, bhm) / 2]),
               ...L.areas.map(a => [a.position_m, ring])];
  const x0 = Math.min(...ext.map(([p, r]) => p[0] - r)) - pad;
  const x1 = Math.max(...ext.map(([p, r]) => p[0] + r)) + pad;
  const y0 = Math.min(...ext.map(([p, r]) => p[1] - r)) - pad;
  const y1 = Math.max(...ext.map(([p, r]) => p[1] + r)) + pad;
  const k = Math.min(W / (x1 - x0), H / (y1 - y0));
  const px = x => (x - x0) * k + (W - (x1 - x0) * k) / 2;
  const py = y => H - ((y - y0) * k + (H - (y1 - y0) * k) / 2);
  tv = {px, py, k, W, H, boxes: {}, labels: [], extent_m: {x0, x1, y0, y1}, ring_m: ring};
  const rings = el("g", {id: "tv-rings"}, svg);
  for (const d of [...(L.safety_distances_m || [])].sort((a, b) => b - a))
    el("circle", {class: "tv-ring", r: d * k, "data-distance-m": d, fill: "#f33",
                  "fill-opacity": 0.08, stroke: "#d33", "stroke-opacity": 0.5}, rings);
  const avoid = [];  // what a label must not cover
  const bx = px(L.robot_base_m[0]), by = py(L.robot_base_m[1]);
  el("circle", {id: "tv-base", cx: bx, cy: by, r: 10, fill: "#778"}, svg);
  avoid.push({x: bx - 10, y: by - 10, w: 20, h: 20});
  const kx = px(L.pick_m[0]), ky = py(L.pick_m[1]);
  el("rect", {id: "tv-pick", x: kx - 6, y: ky - 6, width: 12, height: 12, fill: "#f80"}, svg);
  avoid.push({x: kx - 6, y: ky - 6, w: 12, h: 12});
  const bw = bwm * k, bh = bhm * k, boxRects = [];
  for (const b of L.boxes) {
    const g = el("g", {id: "tv-box-" + b.name, "data-box": b.name}, svg);
    const x = px(b.position_m[0]) - bw / 2, y = py(b.position_m[1]) - bh / 2;
    const frame = el("rect", {x, y, width: bw, height: bh, fill: "#fff", stroke: "#555"}, g);
    const fill = el("rect", {class: "tv-fill", x, y: y + bh, width: bw, height: 0,
                             fill: "#4a4"}, g);
    tv.boxes[b.name] = {g, frame, fill, y, bh};
    boxRects.push({x, y, w: bw, h: bh});
    avoid.push(boxRects[boxRects.length - 1]);
  }
  const dots = L.areas.map(a => {
    const x = px(a.position_m[0]), y = py(a.position_m[1]);
    el("circle", {class: "tv-area", cx: x, cy: y, r: 4, fill: "#bbb"}, svg);
    const r = {x: x - 4, y: y - 4, w: 8, h: 8};
    avoid.push(r);
    return r;
  });
  L.boxes.forEach((b, i) =>
    tv.labels.push(placeLabel(tv.boxes[b.name].g, b.name, boxRects[i], avoid, W, H)));
  L.areas.forEach((a, j) => tv.labels.push(placeLabel(svg, a.name, dots[j], avoid, W, H)));
  el("circle", {id: "tv-op", r: 9, fill: "#c2c", visibility: "hidden"}, svg);
  el("circle", {id: "tv-tcp", r: 7, fill: "#27f", visibility: "hidden"}, svg);
}
function renderTopView(st) {
  if (!st.layout) return;
  if (!tv) buildTopView(st.layout);
  const chosen = st.box || st.last_box;
  for (const b of st.boxes) {
    const t = tv.boxes[b.name]; if (!t) continue;
    const f = b.capacity ? Math.min(1, b.fill / b.capacity) : 0;
    t.fill.setAttribute("height", f * t.bh); t.fill.setAttribute("y", t.y + t.bh * (1 - f));
    t.fill.setAttribute("fill", "rgb(" + Math.round(255 * Math.min(1, 2 * f)) + "," +
                        Math.round(255 * Math.min(1, 2 * (1 - f))) + ",30)");
    t.g.dataset.fill = b.fill;
    t.frame.classList.toggle("chosen", b.name === chosen);
    t.g.classList.toggle("chosen-box", b.name === chosen);
  }
  const show = (id, p) => {
    const e = document.getElementById(id);
    e.setAttribute("visibility", p ? "visible" : "hidden");
    if (p) { e.setAttribute("cx", tv.px(p[0])); e.setAttribute("cy", tv.py(p[1])); }
  };
  show("tv-tcp", st.x_r_m); show("tv-op", st.x_h_m);
  const rings = document.getElementById("tv-rings");
  rings.setAttribute("visibility", st.x_h_m ? "visible" : "hidden");
  if (st.x_h_m) for (const c of rings.children) {
    c.setAttribute("cx", tv.px(st.x_h_m[0])); c.setAttribute("cy", tv.py(st.x_h_m[1]));
  }
}
function render(st) {
  document.getElementById("cell").textContent = st.cell || "";
  const se = document.getElementById("state");
  se.textContent = st.state; se.className = st.state;
  document.getElementById("s").textContent = st.s === null ? "-" : st.s.toFixed(2);
  document.getElementById("t").textContent = st.t_s.toFixed(1);
  document.getElementById("op").textContent = st.h_op_name || "-";
  document.getElementById("box").textContent = st.box || st.last_box || "-";
  document.getElementById("tasks").textContent =
    st.tasks_done + (st.max_tasks ? " / " + st.max_tasks : "");
  document.getElementById("policy").textContent = st.policy;
  document.getElementById("mode").textContent = st.mode;
  document.getElementById("staged").textContent =
    st.staged_policy ? "next: " + st.staged_policy : "";
  const f = st.model_fit;  // the model's error over the last tasks / its test MSE
  document.getElementById("fit").textContent = !f ? "no model" : f.ratio === null
    ? "waiting for the first check" : f.ratio.toFixed(1) + "x its test error over "
    + f.window + " tasks" + (!f.drifted ? "" : f.drift_by === "operations"
      ? " (no longer fits: the operator's operations last otherwise)" : " (no longer fits)");
  document.getElementById("reasons").textContent =
    st.pause_reasons.length ? "paused: " + st.pause_reasons.join(", ") : "";
  document.getElementById("fault").textContent = st.fault ? "fault: " + st.fault : "";
  const w = document.getElementById("warnings"); w.innerHTML = "";
  for (const [k, v] of Object.entries(st.warnings || {})) {
    const d = document.createElement("div"); d.className = "warning"; d.dataset.key = k;
    d.textContent = v; w.appendChild(d);
  }
  renderCpu((st.timing || {}).cpu, st.warnings || {});
  if (!opsBuilt && st.operations) buildOps(st.operations);
  document.querySelectorAll("button.op").forEach(
    b => b.classList.toggle("current", b.textContent === st.h_op_name));
  document.getElementById("pred-head").textContent =
    st.prediction_kind === "value" ? "Monte Carlo value" : "predicted s";
  const tb = document.querySelector("#preds tbody"); tb.innerHTML = "";
  for (const b of st.boxes) {
    const tr = document.createElement("tr");
    const p = st.predictions ? st.predictions[b.name] : null;
    if (b.name === (st.box || st.last_box)) tr.className = "chosen";
    tr.dataset.box = b.name;
    tr.innerHTML = "<td>" + b.name + "</td><td class='pred'>" +
      (p === null || p === undefined ? "-" : p.toFixed(3)) + "</td><td>" + b.fill + "/" +
      b.capacity + "</td>";
    tb.appendChild(tr);
  }
  plot(st.history);
  renderLearning(st.learning, st.exploration, st.model_trial);
  renderFieldTrial(st.field_trial);
  renderTopView(st);
}
function renderCpu(c, warnings) {  // runtime/controller/cpuwatch.py
  const el = document.getElementById("cpu");
  if (!c) { el.textContent = ""; return; }
  const overload = Object.keys(warnings).some(k => k.startsWith("overload"));
  const per = Object.entries(c.processes).map(([n, p]) => n + " " + p.cpu_pct.toFixed(0) + " %"
    + (p.wait_pct === null ? "" : " (waits " + p.wait_pct.toFixed(0) + " %)")).join(", ");
  el.textContent = (overload || c.short ? c.text + ". " : "") + "CPU: " + per
    + (c.busy_pct === null ? "" : "; PC " + c.busy_pct.toFixed(0) + " % busy");
  el.className = overload || c.short ? "warning" : "";
  el.dataset.short = c.short || "";
}
async function poll() {
  try {
    const r = await fetch("/api/status", {headers: hdrs});
    if (r.ok) render(await r.json()); else msg("status: HTTP " + r.status);
  } catch (e) { msg("no connection to the controller"); }
  setTimeout(poll, 250);
}
poll();
</script>
</body></html>
"""
