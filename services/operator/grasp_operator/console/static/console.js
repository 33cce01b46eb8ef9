// zgrasp console: one WebSocket (binary = the latest JPEG frame, text = JSON events) and
// buttons that POST to /api/<action>. Every error the bus returns is shown in words.
"use strict";
const $ = (id) => document.getElementById(id);
const state = { busyHere: "", armBusy: false, lastProgress: 0, objects: [] };
// what the browser test reads: frame count, first-frame time, the last result
// (frames: received; shown: decoded and on screen)
window.zgrasp = { frames: 0, shown: 0, size: 0, loadedAt: performance.now(), firstFrameAt: null,
                  lastResult: null, errors: [] };
document.getElementById("view").onload = (e) => {
  window.zgrasp.shown += 1;
  window.zgrasp.size = e.target.naturalWidth;
};

function showError(action, code, message) {
  const div = document.createElement("div");
  div.textContent = `${action}: ${message} [${code}]`;
  $("errors").appendChild(div);
  window.zgrasp.errors.push({ action, code, message });
  setTimeout(() => div.remove(), 15000);
}

function refreshButtons() {
  const remote = performance.now() - state.lastProgress < 1500;  // another client's pick
  const busy = !!state.busyHere || state.armBusy || remote;
  document.querySelectorAll("#picks button, #reset, #acquire, #retrain")
    .forEach((b) => { b.disabled = busy; });
  $("stop").disabled = false;  // the emergency stop is never disabled
}
setInterval(refreshButtons, 300);

async function api(action, body) {
  try {
    const r = await fetch(`/api/${action}`, {
      method: "POST", headers: { "content-type": "application/json" },
      body: JSON.stringify(body || {}),
    });
    const j = await r.json();
    if (!j.ok) showError(action, j.error.code, j.error.message);
    return j;
  } catch (e) {
    showError(action, "console", `the console did not answer: ${e}`);
    return { ok: false };
  }
}

// --- live view ------------------------------------------------------------------------------
let frameTimes = [];
let lastUrl = null;
function onFrame(data) {
  const url = URL.createObjectURL(new Blob([data], { type: "image/jpeg" }));
  $("view").src = url;
  if (lastUrl) URL.revokeObjectURL(lastUrl);
  lastUrl = url;
  const now = performance.now();
  window.zgrasp.frames += 1;
  if (window.zgrasp.firstFrameAt === null) window.zgrasp.firstFrameAt = now;
  frameTimes.push(now);
  frameTimes = frameTimes.filter((t) => now - t < 2000);
  $("fps").textContent = `${(frameTimes.length / 2).toFixed(1)} fps`;
}

// --- events ---------------------------------------------------------------------------------
function onHello(ev) {
  state.objects = ev.objects;
  $("picks").innerHTML = "";
  for (const o of ev.objects) {
    const b = document.createElement("button");
    b.textContent = `pick ${o}`;
    b.id = `pick-${o}`;
    b.onclick = () => startPick(o);
    $("picks").appendChild(b);
  }
  const sel = $("gripper");
  for (const g of ev.grippers) {
    const opt = document.createElement("option");
    opt.value = g; opt.textContent = `${g}-finger`;
    sel.appendChild(opt);
  }
}

function onHealth(ev) {
  $("health").innerHTML = "";
  for (const [svc, st] of Object.entries(ev.services || {})) {
    const s = document.createElement("span");
    s.className = `pill ${st}`;
    s.id = `health-${svc}`;
    s.textContent = `${svc}: ${st}`;
    $("health").appendChild(s);
  }
}

function onState(ev) {
  state.armBusy = ev.busy;
  $("joints").innerHTML = Object.entries(ev.joints)
    .map(([k, v]) => `<tr><td>${k}</td><td>${v.toFixed(4)}</td></tr>`).join("");
  $("grip").textContent = `${ev.gripper}-finger gripper, ${ev.gripper_command || "?"}, ` +
    `opening ${ev.opening_mm} mm, holds ${ev.held || "nothing"}` +
    (ev.fault ? ` — last fault: ${ev.fault}` : "") + ` · scene ${ev.scene_seed}`;
}

function onProgress(ev) {
  state.lastProgress = performance.now();
  let li = document.querySelector(`#stages li[data-stage="${ev.stage}"]`);
  if (ev.event === "start") {
    if (ev.stage === "describe") $("stages").innerHTML = "";
    li = document.createElement("li");
    li.dataset.stage = ev.stage;
    li.className = "running";
    li.textContent = `${ev.stage} …`;
    $("stages").appendChild(li);
  } else if (li) {
    li.className = ev.ok ? "ok" : "failed";
    li.textContent = `${ev.stage} ${ev.duration_s.toFixed(2)} s ${ev.detail ? "— " + ev.detail : ""}`;
  }
}

function onResult(ev) {
  window.zgrasp.lastResult = ev;
  const r = $("result");
  if (ev.success) {
    r.className = "success";
    r.textContent = `success: picked the ${ev.object} with the ${ev.gripper}-finger gripper ` +
      `in ${ev.cycle_s.toFixed(2)} s`;
  } else {
    r.className = "failure";
    r.textContent = `failed: ${ev.error ? ev.error.message : "unknown"} ` +
      `[${ev.error ? ev.error.code : "failed"}]`;
  }
}

function onError(ev) {
  if (ev.action === "pick") {
    window.zgrasp.lastResult = { success: false, error: ev };
    $("result").className = "failure";
    $("result").textContent = `failed: ${ev.message} [${ev.code}]`;
  }
  showError(ev.action, ev.code, ev.message);
}

function onPerception(ev) {
  $("seen").textContent = ev.ok
    ? (ev.detections.map((d) => `${d.label} ${d.score.toFixed(2)}`).join(", ") || "nothing") +
      (ev.angle_deg !== null ? ` · parallelepiped at ${ev.angle_deg}°` : "")
    : `detector: ${ev.message}`;
}

function onJob(ev) {
  const bar = ev.action === "acquire" ? $("acq-bar") : $("train-bar");
  bar.max = ev.total; bar.value = ev.done;
}

const handlers = {
  hello: onHello, health: onHealth, state: onState, progress: onProgress, result: onResult,
  error: onError, perception: onPerception, job: onJob,
  busy: (ev) => { state.busyHere = ev.busy ? ev.action : ""; refreshButtons(); },
  scene: (ev) => { $("result").className = ""; $("result").textContent =
    `scene ${ev.seed}: ${ev.objects.join(", ")} with the ${ev.gripper}-finger gripper`; },
  stopped: () => { $("result").textContent = "stop sent: the arm holds where it is"; },
  acquired: (ev) => { $("train-result").textContent =
    `acquired ${ev.crops} crops (${ev.missed} scenes missed) into ${ev.out}`; },
  retrained: (ev) => { $("train-result").textContent =
    `retrained: validation MAE ${ev.mae_deg} deg (served model ${ev.served_mae_deg} deg), accepted and hot-reloaded (${ev.model})`; },
};

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { $("conn").className = "pill alive"; $("conn").textContent = "console connected"; };
  ws.onclose = () => {
    $("conn").className = "pill absent"; $("conn").textContent = "console disconnected";
    setTimeout(connect, 1000);
  };
  ws.onmessage = (m) => {
    if (typeof m.data !== "string") return onFrame(m.data);
    const ev = JSON.parse(m.data);
    (handlers[ev.type] || (() => {}))(ev);
  };
}

// --- controls -------------------------------------------------------------------------------
function startPick(obj) {
  $("result").className = ""; $("result").textContent = `picking the ${obj} …`;
  api("pick", { object: obj });
}
$("reset").onclick = async () => {
  const j = await api("reset", { seed: Number($("seed").value), gripper: $("gripper").value });
  if (j.ok) handlers.scene(j);
};
$("stop").onclick = () => api("stop");
$("acquire").onclick = () => api("acquire", { n: Number($("acq-n").value) });
$("retrain").onclick = () => api("retrain", { epochs: Number($("epochs").value) });
connect();
