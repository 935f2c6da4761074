// eplcell panel HMI: renders /api/stream snapshots, sends changes to /api/set with the token.
"use strict";
const $ = (id) => document.getElementById(id);
const NS = "http://www.w3.org/2000/svg";
const SPEEDS = ["low", "medium", "high"];
let last = null, geometryDrawn = false, editing = new Set();

// the token: from the URL fragment (#token=...) once, then kept for this tab only
(function initToken() {
  const m = location.hash.match(/token=([^&]+)/);
  if (m) { sessionStorage.setItem("hmiToken", decodeURIComponent(m[1])); history.replaceState(null, "", location.pathname); }
  $("token").value = sessionStorage.getItem("hmiToken") || "";
  $("token").addEventListener("change", () => sessionStorage.setItem("hmiToken", $("token").value.trim()));
})();

function kv(el, pairs) {
  el.replaceChildren(...pairs.flatMap(([k, v]) => {
    const dt = document.createElement("dt"), dd = document.createElement("dd");
    dt.textContent = k; dd.textContent = v; return [dt, dd];
  }));
}
const f1 = (v) => (v === null || v === undefined) ? "–" : Number(v).toFixed(1);
const xy = (p) => p ? `${f1(p.x ?? p[0])}, ${f1(p.y ?? p[1])} mm` : "–";
function place(el, p) {
  if (!p) { el.setAttribute("visibility", "hidden"); return; }
  el.setAttribute("visibility", "visible");
  el.setAttribute("cx", p[0]); el.setAttribute("cy", p[1]);
}

function drawGeometry(g) {
  const valves = $("valves");
  for (const [x, y, dx, dy] of g.valves) {
    const p = document.createElementNS(NS, "polygon");
    // a small triangle at the nozzle pointing along its jet
    const nx = -dy, ny = dx, s = 9;
    p.setAttribute("points", [[x + dx * s * 1.6, y + dy * s * 1.6], [x + nx * s, y + ny * s], [x - nx * s, y - ny * s]].map((q) => q.join(",")).join(" "));
    p.setAttribute("class", "valve"); valves.appendChild(p);
  }
  $("m1").setAttribute("cx", g.motor1[0]); $("m1").setAttribute("cy", g.motor1[1]);
  $("m2").setAttribute("cx", g.motor2[0]); $("m2").setAttribute("cy", g.motor2[1]);
  geometryDrawn = true;
}

function setSelect(id, value) {
  const el = $(id);
  if (editing.has(id) || document.activeElement === el) return;
  el.value = String(value);
}

function render(s) {
  last = s;
  if (!geometryDrawn && s.geometry) drawGeometry(s.geometry);
  if (!s.mn) { $("mnstate").textContent = "MN starting"; return; }
  const mnOk = s.mn.state === "NMT_MS_OPERATIONAL" || s.mn.state.endsWith("OPERATIONAL");
  $("mnstate").textContent = "MN " + s.mn.state; $("mnstate").className = "badge " + (mnOk ? "ok" : "warn");
  const relay = s.safety ? s.safety.relay : "?";
  $("safety").textContent = "safety " + relay;
  $("safety").className = "badge " + (relay === "RUN" ? "ok" : relay === "AWAIT_RESET" ? "warn" : "bad");
  // the table
  const ev = s.ball_event, fr = s.ball_frame;
  place($("ballEvent"), ev ? [ev.x, ev.y] : null);
  $("ballEvent").classList.toggle("invalid", !!ev && !ev.valid);
  place($("ballFrame"), fr ? [fr.x, fr.y] : null);
  $("target").setAttribute("transform", `translate(${s.target[0]},${s.target[1]})`);
  const r = s.robot, g = s.geometry;
  if (r && r.tcp) {
    $("arm1").setAttribute("points", [g.motor1, r.elbow1, r.tcp].map((p) => p.join(",")).join(" "));
    $("arm2").setAttribute("points", [g.motor2, r.elbow2, r.tcp].map((p) => p.join(",")).join(" "));
    place($("tcp"), r.tcp);
  }
  kv($("positions"), [
    ["event path", ev ? `${xy(ev)}${ev.valid ? "" : " (not valid)"}` : "–"],
    ["frame path", fr ? `${xy(fr)}${fr.stale ? " (stale)" : ""}` : "–"],
    ["target", xy(s.target)],
    ["TCP (FK of actual)", r && r.tcp ? xy(r.tcp) : "–"],
    ["motor angles", r ? `${r.angles_deg[0]}°, ${r.angles_deg[1]}°` : "–"],
    ["camera events in/out", s.camera ? `${s.camera.events_in ?? "–"} / ${s.camera.events_out ?? "–"}` : "–"],
  ]);
  // nodes
  const rows = Object.entries(s.cns).map(([n, c]) => {
    const pl = (s.pres_latency_us || {})[n] || {};
    return `<tr><td>${n}</td><td class="st-${c.state.replace(/^NMT_[A-Z]+_/, "")}">${c.state}</td><td>${c.pres_received}</td><td>${c.pres_missed}</td><td>${c.lost}</td><td>${f1(pl.p50)} / ${f1(pl.p99)}</td></tr>`;
  });
  $("nodes").tBodies[0].innerHTML = rows.join("");
  kv($("cycle"), [["cycles", s.mn.cycles], ["skipped (MNCycTimeExceed)", s.mn.skipped],
                  ["cycle time", s.mn.cycle_us + " µs"], ["SoC late max", f1(s.mn.soc_late_max_us) + " µs"]]);
  const L = s.latency || {}, a = L.sensor_to_preq_us || {}, b = L.arrival_to_preq_us || {};
  kv($("latency"), [["samples", L.samples ?? 0], ["sensor→PReq p50/p99/max", `${f1(a.p50)} / ${f1(a.p99)} / ${f1(a.max)} µs`],
                    ["arrival→PReq p50/p99", `${f1(b.p50)} / ${f1(b.p99)} µs`]]);
  const lp = s.loop;
  kv($("loop"), [["source", s.command.source], ["samples used", lp.samples_used], ["stale cycles", lp.stale_cycles],
                 ["out of workspace", lp.out_of_workspace], ["last error", lp.last_error + (lp.last_error_text && lp.last_error_text !== lp.last_error ? ": " + lp.last_error_text : "")],
                 ["drive states", lp.drive_states.join(", ") + ` (homed ${lp.homed})`]]);
  // controls follow the cell (unless the operator is editing one)
  setSelect("source", s.command.source); setSelect("path", s.command.path); setSelect("speed", s.command.speed);
  setSelect("motion", s.command.motion);
  if (document.activeElement !== $("light")) $("light").checked = !!s.command.light;
  if (s.camera && s.camera.ldsi_preset !== null && s.camera.ldsi_preset !== undefined) setSelect("ldsi", s.camera.ldsi_preset);
  if (s.vision) renderVision(s.vision);
  $("changes").innerHTML = (s.changes || []).slice().reverse().map((c) => `<li>${c.t} ${c.name} = ${JSON.stringify(c.value)}</li>`).join("");
}

function renderVision(v) {
  const form = $("vision");
  if (!form.childElementCount) {
    for (const name of Object.keys(v)) {
      const l = document.createElement("label"); l.textContent = name; l.htmlFor = "v_" + name;
      const i = document.createElement("input"); i.type = "number"; i.id = "v_" + name; i.name = name;
      i.addEventListener("change", () => send({ vision: { [name]: Number(i.value) } }));
      form.append(l, i);
    }
  }
  for (const [name, val] of Object.entries(v)) {
    const i = $("v_" + name); if (i && document.activeElement !== i) i.value = val;
  }
}

async function send(changes) {
  const msg = $("msg");
  msg.className = "msg"; msg.textContent = "sending " + JSON.stringify(changes) + " …";
  try {
    const res = await fetch("/api/set", { method: "POST", headers: { "Content-Type": "application/json", "X-HMI-Token": $("token").value.trim() }, body: JSON.stringify(changes) });
    const body = await res.json().catch(() => ({}));
    if (res.ok && body.ok) { msg.className = "msg ok"; msg.textContent = "applied " + JSON.stringify(body.applied); }
    else { msg.className = "msg err"; msg.textContent = `refused (${res.status}): ${body.error || res.statusText}`; }
    return res.status;
  } catch (e) { msg.className = "msg err"; msg.textContent = "error: " + e; return 0; }
}

for (const [id, name, conv] of [["source", "source", String], ["path", "path", Number], ["speed", "speed", Number], ["motion", "motion", String], ["ldsi", "ldsi_preset", Number]]) {
  $(id).addEventListener("focus", () => editing.add(id));
  $(id).addEventListener("blur", () => editing.delete(id));
  $(id).addEventListener("change", async () => {
    editing.add(id); if ($(id).value !== "") await send({ [name]: conv($(id).value) }); editing.delete(id);
  });
}
$("light").addEventListener("change", () => send({ light: $("light").checked ? 1 : 0 }));
$("manualGo").addEventListener("click", () => send({ manual_x: Number($("manualX").value), manual_y: Number($("manualY").value), source: "manual" }));
$("resetAck").addEventListener("click", () => send({ reset_ack: 1 }));

function connect() {
  const es = new EventSource("/api/stream");
  es.onopen = () => { $("conn").textContent = "live"; $("conn").className = "badge ok"; };
  es.onmessage = (e) => { try { render(JSON.parse(e.data)); } catch (err) { console.error(err); } };
  es.onerror = () => { $("conn").textContent = "reconnecting…"; $("conn").className = "badge bad"; };
}
connect();
