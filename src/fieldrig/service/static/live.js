"use strict";
// The live page: the rig before the shot, the controls (operator token), the shot's
// tracks while it runs, its result and the shot list. Everything from this daemon.

const PALETTE = ["#4cf", "#fa4", "#8e6", "#f6c", "#ff6", "#c9f", "#6fc", "#f86"];
const NOMINAL_COLOUR = "#bbb";
const page = {
  token: "", role: null, cameras: [], tracks: null, nominal: null, result: null,
  live: null, lastShotsKey: null, shotsAsked: 0,
};
const $ = id => document.getElementById(id);
const fmt = (x, d) => (x === null || x === undefined || Number.isNaN(x)) ? "-" : Number(x).toFixed(d);
const esc = s => String(s ?? "").replace(/[&<>"]/g, c => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);

function colourOf(name) {
  let i = page.cameras.indexOf(name);
  if (i < 0) { page.cameras.push(name); i = page.cameras.length - 1; }
  return PALETTE[i % PALETTE.length];
}
const swatch = name => `<span class="swatch" style="background:${colourOf(name)}"></span>${esc(name)}`;

// --- HTTP -------------------------------------------------------------------------------
async function api(method, path, body) {
  const headers = { Authorization: `Bearer ${page.token}` };
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const reply = await fetch(`api/v1/${path}`, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  let data = null;
  try { data = await reply.json(); } catch (_) { data = null; }
  return { ok: reply.ok, status: reply.status, data };
}

function showRefusal(reply) {
  const box = $("refusal");
  const detail = reply.data && reply.data.detail;
  const reasons = detail && detail.reasons ? detail.reasons : [typeof detail === "string" ? detail : JSON.stringify(detail)];
  box.innerHTML = `<b>${reply.status === 409 ? "refused (409)" : `error ${reply.status}`}</b><ul>` +
    reasons.map(r => `<li>${esc(r)}</li>`).join("") + "</ul>";
  box.hidden = false;
}

async function act(method, path, body, describe) {
  $("refusal").hidden = true;
  $("action-result").textContent = `${describe}\u2026`;
  const reply = await api(method, path, body);
  if (!reply.ok) { $("action-result").textContent = ""; showRefusal(reply); return null; }
  $("action-result").textContent = `${describe}: done`;
  return reply.data;
}

// --- plots ------------------------------------------------------------------------------
function niceStep(span, count) {
  const raw = span / Math.max(count, 1), mag = 10 ** Math.floor(Math.log10(raw));
  const f = raw / mag;
  return (f < 1.5 ? 1 : f < 3 ? 2 : f < 7 ? 5 : 10) * mag;
}

// series: [{colour, points: [[x, y]], width, dash}]
function drawPlot(canvas, series, opts) {
  const g = canvas.getContext("2d"), W = canvas.width, H = canvas.height;
  const L = 58, R = 12, T = 22, B = 40;
  g.clearRect(0, 0, W, H);
  let [x0, x1, y0, y1] = opts.range || [Infinity, -Infinity, Infinity, -Infinity];
  if (!opts.range) {
    for (const s of series) for (const [x, y] of s.points) {
      x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
    }
    if (!Number.isFinite(x0)) [x0, x1, y0, y1] = opts.empty;
    if (opts.yFloor !== undefined) y0 = Math.min(y0, opts.yFloor);
    const py = (y1 - y0) * 0.05 || 1; y0 -= py; y1 += py;
    if (x1 === x0) x1 = x0 + 1;
  }
  const X = x => L + (W - L - R) * (x - x0) / (x1 - x0), Y = y => H - B - (H - T - B) * (y - y0) / (y1 - y0);
  g.font = "12px system-ui, sans-serif"; g.strokeStyle = "#444"; g.fillStyle = "#999"; g.lineWidth = 1;
  g.strokeRect(L, T, W - L - R, H - T - B);
  const sx = niceStep(x1 - x0, 8), sy = niceStep(y1 - y0, 6);
  g.textAlign = "center";
  for (let v = Math.ceil(x0 / sx) * sx; v <= x1 + 1e-9; v += sx) {
    g.strokeStyle = "#2a2a2a"; g.beginPath(); g.moveTo(X(v), T); g.lineTo(X(v), H - B); g.stroke();
    g.strokeStyle = "#666"; g.beginPath(); g.moveTo(X(v), H - B); g.lineTo(X(v), H - B + 4); g.stroke();
    g.fillText(Number(v.toFixed(6)).toString(), X(v), H - B + 16);
  }
  g.textAlign = "right";
  for (let v = Math.ceil(y0 / sy) * sy; v <= y1 + 1e-9; v += sy) {
    g.strokeStyle = "#2a2a2a"; g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(W - R, Y(v)); g.stroke();
    g.strokeStyle = "#666"; g.beginPath(); g.moveTo(L - 4, Y(v)); g.lineTo(L, Y(v)); g.stroke();
    g.fillText(Number(v.toFixed(6)).toString(), L - 6, Y(v) + 4);
  }
  g.textAlign = "center"; g.fillStyle = "#bbb";
  g.fillText(opts.xLabel, L + (W - L - R) / 2, H - 6);
  g.save(); g.translate(14, T + (H - T - B) / 2); g.rotate(-Math.PI / 2); g.fillText(opts.yLabel, 0, 0); g.restore();
  g.textAlign = "left"; g.fillText(opts.title, L, 14);
  g.save(); g.beginPath(); g.rect(L, T, W - L - R, H - T - B); g.clip();
  for (const s of series) {
    if (!s.points.length) continue;
    g.strokeStyle = s.colour; g.fillStyle = s.colour; g.lineWidth = s.width || 1.2;
    g.setLineDash(s.dash || []);
    g.beginPath();
    s.points.forEach(([x, y], i) => (i ? g.lineTo(X(x), Y(y)) : g.moveTo(X(x), Y(y))));
    g.stroke();
    if (s.marks) for (const [x, y] of s.points) g.fillRect(X(x) - 1, Y(y) - 1, 2, 2);
  }
  g.restore(); g.setLineDash([]);
}

function drawShot() {
  const tr = page.tracks, fire = tr && tr.fire_time_us;
  const rSeries = [], vSeries = [];
  const nominal = page.nominal;
  if (nominal && nominal.charge_kg) {
    rSeries.push({ colour: NOMINAL_COLOUR, dash: [5, 4], width: 1.5,
                   points: nominal.t_ms.map((t, i) => [t, nominal.r_m[i]]).filter(p => p[0] <= 60) });
    vSeries.push({ colour: NOMINAL_COLOUR, dash: [5, 4], width: 1.5,
                   points: nominal.r_m.map((r, i) => [r, nominal.v_mps[i]]).filter(p => p[0] >= 2) });
  }
  let points = 0;
  if (tr && fire) {
    for (const [camera, sectors] of Object.entries(tr.cameras || {})) {
      const colour = colourOf(camera);
      for (const s of sectors) {
        if (!s.t_us || !s.t_us.length) continue;
        points += s.t_us.length;
        rSeries.push({ colour, marks: true, points: s.t_us.map((t, i) => [(t - fire) / 1000, s.r_m[i]]) });
        vSeries.push({ colour, marks: true, points: s.r_m.map((r, i) => [r, s.v_mps[i]]) });
      }
    }
  }
  const tMax = rSeries.length > 1 ? undefined : 40;
  drawPlot($("plot-r"), rSeries, { title: "radius r(t), every sector; dashed: Eq. 19-20 at the nominal charge",
    xLabel: "time after fire (ms)", yLabel: "radius (m)", empty: [0, tMax || 40, 0, 12], yFloor: 0 });
  drawPlot($("plot-v"), vSeries, { title: "velocity v(R), every sector; dashed: nominal charge",
    xLabel: "radius (m)", yLabel: "velocity (m/s)", empty: [0, 12, 300, 800] });
  $("plot-shot").textContent = tr ? `${tr.shot_id} (revision ${tr.revision}, ${points} points)` : "";
  $("plot-shot").dataset.points = points;
  $("legend").innerHTML = page.cameras.map(n => `<span>${swatch(n)}</span>`).join("") +
    (nominal && nominal.charge_kg ? `<span><span class="swatch" style="background:${NOMINAL_COLOUR}"></span>nominal ${nominal.charge_kg} kg TNT</span>` : "");
}

// --- the rig ------------------------------------------------------------------------------
function ageOf(iso) {
  if (!iso) return "-";
  const s = (Date.now() - Date.parse(iso)) / 1000;
  return s < 120 ? `${s.toFixed(0)} s` : s < 7200 ? `${(s / 60).toFixed(0)} min` : `${(s / 3600).toFixed(1)} h`;
}

function syncCells(sync, name) {
  if (!sync || !sync.cameras || !sync.cameras[name]) return "<td>-</td><td>-</td><td>-</td>";
  const row = sync.cameras[name];
  const pass = row.status ? row.status === "PASS" : row.ok;
  const offset = row.offset_us !== undefined && row.offset_us !== null
    ? `${fmt(row.offset_us, 2)} &plusmn; ${fmt(row.uncertainty_us, 2)}` : (sync.method === "led" ? "-" : `clock fit`);
  const why = row.reason ? ` title="${esc(row.reason)}"` : "";
  return `<td class="${pass ? "good" : "bad"}"${why}>${pass ? "PASS" : "FAIL"} <span class="note">${esc(sync.method)}</span></td>` +
    `<td>${offset}</td><td>${ageOf(sync.at)}</td>`;
}

function onLive(m) {
  page.live = m;
  $("station").textContent = m.station;
  const shot = m.shot;
  $("state").textContent = shot.state; $("state").className = `badge ${shot.state}`;
  const w = shot.window;
  $("shot-line").textContent = shot.shot_id ? `shot ${shot.shot_id}` + (w ? ` (${w.label || "no label"}, ${w.pre_trigger_ms} + ${w.post_trigger_ms} ms)` : "") : "no shot armed";
  const rows = [];
  for (const [name, c] of Object.entries(m.cameras)) {
    const d = c.drops, lost = d.camera || d.bus;
    rows.push(`<tr data-camera="${esc(name)}"><td>${swatch(name)}</td>` +
      `<td class="${c.state === "streaming" ? "good" : "bad"}" title="${esc(c.error || "")}">${esc(c.state)}</td>` +
      `<td>${fmt(c.rate_ev_s / 1e6, 2)} M</td>` +
      `<td class="${lost ? "bad" : ""}">${d.camera} / ${d.bus} / ${d.extractor_skipped} / ${d.extractor_thinned}</td>` +
      `<td class="${c.clock_locked ? "good" : "bad"}">${c.clock_locked ? "locked" : "not locked"} <span class="note">${esc(c.clock_method)}</span></td>` +
      `<td>${fmt(c.clock_residual_us, 2)}</td><td>${fmt(c.temperature_c, 1)}</td>` + syncCells(m.sync, name) + "</tr>");
  }
  $("cams").tBodies[0].innerHTML = rows.join("");
  const ctl = m.controller;
  $("controller").innerHTML = `pulse controller: <span class="${ctl.connected ? "good" : "bad"}">${ctl.connected ? "connected" : "not connected"}</span>` +
    `, ${ctl.armed ? "armed" : "not armed"}, ${ctl.can_fire ? "simulated (fires on command)" : "fires from its own switch"}` +
    `, line faults ${ctl.line_faults} <span class="note">${esc(ctl.detail)}</span>` +
    (m.extractor ? ` &middot; live extractor reads ${m.extractor.keep_every === 1 ? "every event" : `1 run in ${m.extractor.keep_every}`}` : "");
  $("faults").textContent = (shot.last_fault ? `last fault: ${shot.last_fault}` : "") +
    (m.faults && m.faults.length ? ` ${m.faults.length} recent fault(s): ${m.faults[m.faults.length - 1]}` : "");
  const est = m.estimates;
  const erows = [];
  if (est && est.cameras) for (const name of page.cameras.filter(n => n in est.cameras)) {
    const e = est.cameras[name];
    erows.push(`<tr><td>${swatch(name)}</td><td>${fmt(e.radius_m, 2)}</td><td>${fmt(e.velocity_mps, 0)}</td>` +
      `<td>${fmt(e.estimate_t_after_fire_ms, 1)}</td><td>${e.sectors_ok}</td><td>${e.first_events}</td>` +
      `<td>${fmt(e.outer_window_m, 1)}</td><td>${e.thinned_events}</td></tr>`);
  }
  $("estimates").tBodies[0].innerHTML = erows.join("");
  updateControls();
  const shotsKey = `${m.result_key}`;
  if (shotsKey !== page.lastShotsKey) { page.lastShotsKey = shotsKey; loadShots(); }
}

function updateControls() {
  const op = page.role === "operator", m = page.live;
  const state = m ? m.shot.state : "idle";
  for (const b of document.querySelectorAll("button.op")) b.disabled = !op;
  if (op && m) {
    $("arm").disabled = state !== "idle";
    $("disarm").disabled = state === "idle";
    $("fire").disabled = !(state === "armed" && m.controller.can_fire);
  }
  $("control-note").textContent = page.role === null ? "" : op ? `operator ${page.whoName}` : `${page.role} token: read-only`;
}

// --- the result ---------------------------------------------------------------------------
function onResult(r) {
  page.result = r;
  $("result-shot").textContent = r ? `${r.shot_id} (${r.label || "no label"})` : "";
  if (!r) return;
  $("table2").hidden = $("table3").hidden = false;
  const off = r.offline, live = r.live;
  $("result-state").textContent = r.offline_pending ? "offline analysis running\u2026" :
    off ? `offline analysis done ${r.analysed_at || ""}` : (r.offline_error ? `offline analysis failed: ${r.offline_error}` : "no offline analysis");
  const cams = page.cameras;
  const rows2 = (off ? off.velocity_at : (live ? live.velocity_at : [])) || [];
  const liveAt = {}; for (const row of (live && live.velocity_at) || []) liveAt[row.distance_m] = row;
  $("table2").tHead.innerHTML = `<tr><th>distance m</th><th>${off ? "offline" : "live"} median</th><th>low</th><th>high</th><th>sectors</th>` +
    cams.map(c => `<th>${swatch(c)}</th>`).join("") + `<th>nominal (Eq. 19-20)</th><th>live</th><th>live - offline</th></tr>`;
  $("table2").tBodies[0].innerHTML = rows2.map(row => {
    const lv = liveAt[row.distance_m], diff = off && lv && lv.velocity_mps && row.velocity_mps ? 100 * (lv.velocity_mps - row.velocity_mps) / row.velocity_mps : null;
    return `<tr><td>${fmt(row.distance_m, 1)}</td><td>${fmt(row.velocity_mps, 1)}</td><td>${fmt(row.low_mps, 1)}</td>` +
      `<td>${fmt(row.high_mps, 1)}</td><td>${row.count}</td>` + cams.map(c => `<td>${fmt((row.per_camera || {})[c], 1)}</td>`).join("") +
      `<td>${fmt(row.empirical_mps, 1)}</td><td>${fmt(lv && lv.velocity_mps, 1)}</td><td>${diff === null ? "-" : `${fmt(diff, 2)} %`}</td></tr>`;
  }).join("");
  const charges = (off ? off.charge_equivalent : (live ? live.charge_equivalent : [])) || [];
  const perCam = {}; for (const row of (off && off.charge_per_camera) || []) perCam[row.distance_m] = row.per_camera;
  $("table3").tHead.innerHTML = `<tr><th>distance m</th><th>charge</th><th>low</th><th>high</th>` +
    (off ? cams.map(c => `<th>${swatch(c)}</th>`).join("") : "") + "</tr>";
  $("table3").tBodies[0].innerHTML = charges.map(row => `<tr><td>${fmt(row.distance_m, 1)}</td><td>${fmt(row.charge_kg, 3)}</td>` +
    `<td>${fmt(row.low_kg, 3)}</td><td>${fmt(row.high_kg, 3)}</td>` +
    (off ? cams.map(c => `<td>${fmt((perCam[row.distance_m] || {})[c], 3)}</td>`).join("") : "") + "</tr>").join("");
  const combined = off ? off.charge_combined : live && live.charge_combined;
  $("combined").innerHTML = combined ? `combined charge (${off ? "offline" : "live"}): <b>${fmt(combined.charge_kg, 3)} kg TNT</b>` +
    ` [${fmt(combined.low_kg, 3)}, ${fmt(combined.high_kg, 3)}] <span class="note">${esc(combined.method)}</span>` : "";
  $("result-section").dataset.ready = off ? "offline" : "live";
}

async function download(path, name) {
  const reply = await fetch(`api/v1/${path}`, { headers: { Authorization: `Bearer ${page.token}` } });
  if (!reply.ok) { showRefusal({ status: reply.status, data: await reply.json().catch(() => null) }); return; }
  const url = URL.createObjectURL(await reply.blob());
  const a = document.createElement("a"); a.href = url; a.download = name; a.click();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

async function loadShots() {
  if (!page.token) return;
  const asked = ++page.shotsAsked;
  const reply = await api("GET", "shots");
  if (!reply.ok || asked !== page.shotsAsked) return;  // a newer list is on its way
  $("shots").tBodies[0].innerHTML = reply.data.shots.slice(0, 30).map(s => {
    const v = ((s.offline || {}).velocity_at || []).map(r => fmt(r.velocity_mps, 0)).join(" / ") || "-";
    const w = ((s.offline || {}).charge_combined || {}).charge_kg;
    const id = esc(s.shot_id);
    return `<tr><td>${id}</td><td>${esc(s.label)}</td><td>${esc((s.closed_at || "").slice(0, 19))}</td>` +
      `<td class="${s.fault ? "bad" : ""}">${esc(s.ended_by)}${s.fault ? `: ${esc(s.fault)}` : ""}</td><td>${v}</td><td>${fmt(w, 3)}</td>` +
      `<td><a href="#" data-dl="shots/${id}/file" data-name="${id}.h5">shot file</a> &middot; ` +
      `<a href="#" data-dl="shots/${id}" data-name="${id}.json">summary</a></td></tr>`;
  }).join("");
}

// --- the stream -----------------------------------------------------------------------------
async function connect() {
  page.token = $("token").value.trim();
  sessionStorage.setItem("fieldrig-token", page.token);
  const conn = $("conn");
  const me = await api("GET", "whoami").catch(err => ({ ok: false, status: 0, data: { detail: String(err) } }));
  if (!me.ok) { conn.textContent = `${me.status}: ${me.data && me.data.detail}`; conn.className = "bad"; return; }
  page.role = me.data.role; page.whoName = me.data.name;
  $("who").textContent = `${me.data.name} (${me.data.role})`;
  updateControls();
  const nominal = await api("GET", "live/nominal");
  if (nominal.ok) page.nominal = nominal.data;
  drawShot();
  try {
    const reply = await fetch("api/v1/live", { headers: { Authorization: `Bearer ${page.token}` } });
    if (!reply.ok) { conn.textContent = `${reply.status}`; return; }
    conn.textContent = "connected"; conn.className = "good";
    const reader = reply.body.getReader(), decoder = new TextDecoder();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer += decoder.decode(value, { stream: true });
      let cut;
      while ((cut = buffer.indexOf("\n\n")) >= 0) {
        const block = buffer.slice(0, cut); buffer = buffer.slice(cut + 2);
        const lines = block.split("\n");
        const kind = (lines.find(l => l.startsWith("event: ")) || "event: live").slice(7);
        const data = lines.filter(l => l.startsWith("data: ")).map(l => l.slice(6)).join("\n");
        if (!data) continue;
        const body = JSON.parse(data);
        if (kind === "live") { for (const n of Object.keys(body.cameras)) colourOf(n); onLive(body); }
        else if (kind === "tracks") { page.tracks = body; drawShot(); }
        else if (kind === "result") onResult(body);
      }
    }
    conn.textContent = "stream ended"; conn.className = "bad";
  } catch (err) { conn.textContent = `disconnected: ${err}`; conn.className = "bad"; }
  setTimeout(connect, 2000);
}

// --- controls -------------------------------------------------------------------------------
function armWindow() {
  return { label: $("arm-label").value, pre_trigger_ms: Number($("arm-pre").value),
           post_trigger_ms: Number($("arm-post").value), timeout_s: Number($("arm-timeout").value) };
}
$("arm").onclick = () => {
  const w = armWindow();
  $("confirm-text").textContent = `Arm shot "${w.label || "no label"}": ${w.pre_trigger_ms} ms before and ${w.post_trigger_ms} ms after the fire, auto-disarm after ${w.timeout_s} s?`;
  $("confirm").hidden = false;
};
$("confirm-no").onclick = () => { $("confirm").hidden = true; };
$("confirm-yes").onclick = async () => {
  $("confirm").hidden = true;
  const reply = await act("POST", "arm", armWindow(), "arm");
  if (reply) $("action-result").textContent = `armed ${reply.shot_id}`;
};
$("disarm").onclick = () => act("POST", "disarm", undefined, "disarm");
$("fire").onclick = () => act("POST", "fire", undefined, "fire");
$("recover").onclick = () => act("POST", "controller/recover", undefined, "recover controller");
$("sync").onclick = async () => {
  const report = await act("POST", "sync-check", undefined, "sync check");
  if (report) $("action-result").textContent = `sync check (${report.method}): ${report.ok ? "PASS" : `FAIL ${report.detail}`}`;
};
$("refresh-shots").onclick = loadShots;
$("shots").onclick = ev => {
  const a = ev.target.closest("a[data-dl]");
  if (a) { ev.preventDefault(); download(a.dataset.dl, a.dataset.name); }
};
$("connect").onclick = connect;
$("token").onkeydown = ev => { if (ev.key === "Enter") connect(); };

// A link may carry ?token=...: keep it for this tab only, and take it out of the address bar.
const given = new URLSearchParams(location.search).get("token");
if (given) { sessionStorage.setItem("fieldrig-token", given); window.history.replaceState(null, "", location.pathname); }
$("token").value = sessionStorage.getItem("fieldrig-token") || "";
drawShot();
updateControls();
if ($("token").value) connect();
