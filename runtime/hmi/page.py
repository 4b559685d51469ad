"""The operator's web page (one self-contained HTML document, no external resources).

It polls ``GET /api/status`` a few times a second and draws: the state and any pause reason,
fault or warning; the current operation; the chosen box and the predicted s of every box; the
box fill levels; a live plot of s over the last minute. Its buttons send
``POST /api/button {"button": name}``: one per operator operation (from the status), and
start, pause, resume/ack, finish, stop, boxes replaced. A policy/model form sends
``POST /api/policy``. With a model registry (runtime/learning/learner.py) a card shows the
running model, the candidate in training with its progress, and the last decision (promoted,
rejected, failed) and why; its buttons send ``POST /api/retrain`` and ``POST /api/rollback``.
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
 #warnings div { color: #a40; } #fault { color: #c00; white-space: pre-wrap; }
 #message { min-height: 1.2em; color: #555; }
 canvas { background: #fff; border: 1px solid #ccc; }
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
  <div id="model-explore"></div>
  <button id="btn-retrain">Retrain now</button>
  <button id="btn-rollback">Roll back</button>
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
function renderLearning(l, x) {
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
    + f.window + " tasks" + (f.drifted ? " (no longer fits)" : "");
  document.getElementById("reasons").textContent =
    st.pause_reasons.length ? "paused: " + st.pause_reasons.join(", ") : "";
  document.getElementById("fault").textContent = st.fault ? "fault: " + st.fault : "";
  const w = document.getElementById("warnings"); w.innerHTML = "";
  for (const [k, v] of Object.entries(st.warnings || {})) {
    const d = document.createElement("div"); d.className = "warning"; d.dataset.key = k;
    d.textContent = v; w.appendChild(d);
  }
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
  renderLearning(st.learning, st.exploration);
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
