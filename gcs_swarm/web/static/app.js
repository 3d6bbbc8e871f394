// gcs-swarm web view: one page for the live flight (websocket) and for a replayed flight log.
// Messages: see gcs_swarm/web/scene.py. Everything is drawn on canvas from typed arrays, one
// path per group, so 1,000 vehicles draw in a few milliseconds; a redraw happens only when a
// frame arrives or the view moves.
"use strict";

const $ = (id) => document.getElementById(id);
const MODE = document.body.dataset.mode;
const TRAIL = 40;  // frames of trail kept per vehicle (4 s at 10 Hz)
const PALETTE = ["#ffffff", "#4e9af1", "#f28e2b", "#59a14f", "#e15759", "#b07aa1", "#76b7b2",
  "#edc948", "#ff9da7", "#9c755f", "#8cd17d", "#a0cbe8", "#f1ce63", "#d37295", "#86bcb6"];

let scene = null;        // the scene message
let frame = null;        // the frame drawn now
let trail = null;        // live: Float32Array(N * TRAIL * 3), ring; replay: computed
let trailHead = 0, trailLen = 0;
let view = null;         // {cn, ce, scale}: top view centre [m] and pixels per metre
let dirty = true;
let ws = null;
let replay = null;       // {t, pos, err, alive, K}
let cmdSeq = 0;

function b64(s, Type) {
  if (!s) return null;
  const bin = atob(s);
  const u8 = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) u8[i] = bin.charCodeAt(i);
  return new Type(u8.buffer);
}
const colour = (g) => PALETTE[g % PALETTE.length];
const fmt = (x, d = 2) => (x === null || x === undefined || !isFinite(x)) ? "-" : Number(x).toFixed(d);
const uavName = (i) => scene ? `uav ${i}` + (scene.sysid && scene.sysid[i] ? ` (sysid ${scene.sysid[i]})` : "") : `uav ${i}`;

// ---------------------------------------------------------------------------------- the view

function resize(c) {
  const r = c.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(r.width * dpr)), h = Math.max(1, Math.round(r.height * dpr));
  if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
  return [w, h, dpr];
}

function fit() {
  if (!scene) return;
  let nmin = Infinity, nmax = -Infinity, emin = Infinity, emax = -Infinity;
  const add = (n, e) => { if (isFinite(n) && isFinite(e)) { nmin = Math.min(nmin, n); nmax = Math.max(nmax, n); emin = Math.min(emin, e); emax = Math.max(emax, e); } };
  // the swarm with a margin when it is known (the route may be kilometres long), else the route
  if (frame && frame.pos) for (let i = 0; i < frame.n; i++) add(frame.pos[3 * i], frame.pos[3 * i + 1]);
  if (isFinite(nmin)) {
    const span = Math.max(nmax - nmin, emax - emin), pad = Math.max(30, 0.6 * span);
    const cn = (nmin + nmax) / 2, ce = (emin + emax) / 2, near = Math.max(150, 2 * span);
    nmin -= pad; nmax += pad; emin -= pad; emax += pad;
    for (const o of scene.obstacles || []) {  // and the obstacles the swarm is about to meet
      const r = o.radius_m + (o.safety_distance_m || 0), [on, oe] = o.center_ned_m;
      if (Math.hypot(on - cn, oe - ce) - r < near) { add(on - r - 10, oe - r - 10); add(on + r + 10, oe + r + 10); }
    }
  } else {
    for (const p of scene.route || []) add(p[0], p[1]);
    for (const o of scene.obstacles || []) { const r = o.radius_m + (o.safety_distance_m || 0); add(o.center_ned_m[0] - r, o.center_ned_m[1] - r); add(o.center_ned_m[0] + r, o.center_ned_m[1] + r); }
  }
  if (!isFinite(nmin)) { nmin = -50; nmax = 50; emin = -50; emax = 50; }
  const [w, h] = resize($("top"));
  const span = Math.max((nmax - nmin) / h, (emax - emin) / w, 1e-3);
  view = { cn: (nmin + nmax) / 2, ce: (emin + emax) / 2, scale: 0.9 / span };
  dirty = true;
}

function allInView() {
  const c = $("top"), [w, h] = resize(c), m = 0.04;
  for (let i = 0; i < frame.n; i++) {
    const pn = frame.pos[3 * i], pe = frame.pos[3 * i + 1];
    if (!isFinite(pn) || !isFinite(pe)) continue;
    const [x, y] = toPx(pn, pe, w, h);
    if (x < m * w || x > (1 - m) * w || y < m * h || y > (1 - m) * h) return false;
  }
  return true;
}

function toPx(n, e, w, h) { return [w / 2 + (e - view.ce) * view.scale, h / 2 - (n - view.cn) * view.scale]; }

function drawTop() {
  const c = $("top"), [w, h, dpr] = resize(c), g = c.getContext("2d");
  g.fillStyle = "#10141a"; g.fillRect(0, 0, w, h);
  if (!scene || !view) return;
  const s = view.scale;
  // grid every 10^k metres
  const step = Math.pow(10, Math.ceil(Math.log10(80 / s)));
  g.strokeStyle = "#1c232d"; g.lineWidth = 1; g.beginPath();
  const e0 = view.ce - w / 2 / s, n0 = view.cn - h / 2 / s;
  for (let e = Math.ceil(e0 / step) * step; e < e0 + w / s; e += step) { const [x] = toPx(0, e, w, h); g.moveTo(x, 0); g.lineTo(x, h); }
  for (let n = Math.ceil(n0 / step) * step; n < n0 + h / s; n += step) { const [, y] = toPx(n, 0, w, h); g.moveTo(0, y); g.lineTo(w, y); }
  g.stroke();
  g.fillStyle = "#4a5567"; g.font = `${11 * dpr}px sans-serif`; g.fillText(`grid ${step} m`, w - 80 * dpr, h - 8 * dpr);
  // obstacles: the body, then the safety distance around it (dashed)
  for (const o of scene.obstacles || []) {
    const [x, y] = toPx(o.center_ned_m[0], o.center_ned_m[1], w, h);
    g.fillStyle = "rgba(224,96,94,0.25)"; g.strokeStyle = "#e0605e"; g.lineWidth = 1.5 * dpr;
    g.beginPath(); g.arc(x, y, o.radius_m * s, 0, 2 * Math.PI); g.fill(); g.stroke();
    if (o.safety_distance_m) {
      g.setLineDash([5 * dpr, 4 * dpr]); g.strokeStyle = "rgba(224,96,94,0.7)";
      g.beginPath(); g.arc(x, y, (o.radius_m + o.safety_distance_m) * s, 0, 2 * Math.PI); g.stroke(); g.setLineDash([]);
    }
  }
  // the leader's route
  const route = scene.route || [];
  if (route.length > 1) {
    g.strokeStyle = "rgba(255,255,255,0.35)"; g.lineWidth = 1.5 * dpr; g.setLineDash([8 * dpr, 6 * dpr]); g.beginPath();
    route.forEach((p, k) => { const [x, y] = toPx(p[0], p[1], w, h); k ? g.lineTo(x, y) : g.moveTo(x, y); });
    g.stroke(); g.setLineDash([]);
  }
  if (!frame || !frame.pos) { c.dataset.markers = "0"; return; }
  const n = frame.n, pos = frame.pos, groups = scene.group, G = Math.max(...groups) + 1;
  // trails, one path per group
  const tr = trailPoints();
  if (tr) {
    g.lineWidth = 1 * dpr;
    for (let gi = 0; gi < G; gi++) {
      g.strokeStyle = colour(gi); g.globalAlpha = 0.35; g.beginPath();
      for (let i = 0; i < n; i++) {
        if (groups[i] !== gi) continue;
        let started = false;
        for (let k = 0; k < tr.len; k++) {
          const o = tr.at(k, i); const pn = tr.buf[o], pe = tr.buf[o + 1];
          if (!isFinite(pn)) { started = false; continue; }
          const [x, y] = toPx(pn, pe, w, h);
          started ? g.lineTo(x, y) : g.moveTo(x, y); started = true;
        }
      }
      g.stroke();
    }
    g.globalAlpha = 1;
  }
  // planned slots: hollow squares
  if (frame.slot) {
    const q = Math.max(2, Math.min(5, 0.4 * s)) * dpr;
    for (let gi = 0; gi < G; gi++) {
      g.strokeStyle = colour(gi); g.globalAlpha = 0.6; g.lineWidth = 1; g.beginPath();
      for (let i = 0; i < n; i++) {
        if (groups[i] !== gi) continue;
        const sn = frame.slot[3 * i], se = frame.slot[3 * i + 1];
        if (!isFinite(sn)) continue;
        const [x, y] = toPx(sn, se, w, h); g.rect(x - q, y - q, 2 * q, 2 * q);
      }
      g.stroke();
    }
    g.globalAlpha = 1;
  }
  // the vehicles: filled discs by group; lost ones as red crosses; not flying as grey rings
  const r = Math.max(2.5, Math.min(7, 0.5 * s)) * dpr;
  let markers = 0;
  for (let gi = 0; gi < G; gi++) {
    g.fillStyle = colour(gi); g.beginPath();
    for (let i = 0; i < n; i++) {
      if (groups[i] !== gi || (frame.state && frame.state[i] !== 0)) continue;
      const pn = pos[3 * i], pe = pos[3 * i + 1];
      if (!isFinite(pn) || !isFinite(pe)) continue;
      const [x, y] = toPx(pn, pe, w, h);
      const rr = i === 0 ? 1.6 * r : r;
      g.moveTo(x + rr, y); g.arc(x, y, rr, 0, 2 * Math.PI); markers++;
    }
    g.fill();
  }
  if (frame.state) {
    g.lineWidth = 2 * dpr; g.strokeStyle = "#e0605e"; g.beginPath();
    const grey = [];
    for (let i = 0; i < n; i++) {
      if (frame.state[i] === 0) continue;
      const pn = pos[3 * i], pe = pos[3 * i + 1];
      if (!isFinite(pn) || !isFinite(pe)) continue;
      const [x, y] = toPx(pn, pe, w, h); markers++;
      if (frame.state[i] === 1) { g.moveTo(x - r, y - r); g.lineTo(x + r, y + r); g.moveTo(x + r, y - r); g.lineTo(x - r, y + r); }
      else grey.push([x, y]);
    }
    g.stroke();
    g.strokeStyle = "#7b8594"; g.lineWidth = 1.5 * dpr; g.beginPath();
    for (const [x, y] of grey) { g.moveTo(x + r, y); g.arc(x, y, r, 0, 2 * Math.PI); }
    g.stroke();
  }
  // the closest pair
  if (frame.min_sep && frame.min_sep.uavs) {
    const [i, j] = frame.min_sep.uavs;
    const [x1, y1] = toPx(pos[3 * i], pos[3 * i + 1], w, h), [x2, y2] = toPx(pos[3 * j], pos[3 * j + 1], w, h);
    g.strokeStyle = "#edc948"; g.lineWidth = 2 * dpr; g.beginPath(); g.moveTo(x1, y1); g.lineTo(x2, y2); g.stroke();
  }
  c.dataset.markers = String(markers);
}

function drawSide() {
  const c = $("side"), [w, h, dpr] = resize(c), g = c.getContext("2d");
  g.fillStyle = "#10141a"; g.fillRect(0, 0, w, h);
  if (!scene || !view || !frame || !frame.pos) return;
  const n = frame.n, pos = frame.pos;
  let amax = 10;
  for (let i = 0; i < n; i++) { const a = -pos[3 * i + 2]; if (isFinite(a)) amax = Math.max(amax, a); }
  amax *= 1.25;
  const top = 18 * dpr, bottom = h - 14 * dpr, ay = (a) => bottom - (a / amax) * (bottom - top);
  g.strokeStyle = "#2a3240"; g.beginPath(); g.moveTo(0, ay(0)); g.lineTo(w, ay(0)); g.stroke();
  g.fillStyle = "#4a5567"; g.font = `${11 * dpr}px sans-serif`;
  for (const a of [0, amax / 2.5, amax / 1.25]) g.fillText(`${a.toFixed(0)} m`, 4 * dpr, ay(a) - 2);
  for (const o of scene.obstacles || []) {
    const [x] = toPx(0, o.center_ned_m[1], w, h), rr = o.radius_m * view.scale;
    const topA = o.type === "cylinder" ? (o.top_down_m === null ? amax : -o.top_down_m) : -o.center_ned_m[2] + o.radius_m;
    const botA = o.type === "cylinder" ? 0 : -o.center_ned_m[2] - o.radius_m;
    g.fillStyle = "rgba(224,96,94,0.2)"; g.fillRect(x - rr, ay(topA), 2 * rr, ay(botA) - ay(topA));
  }
  const groups = scene.group, G = Math.max(...groups) + 1, r = 2.5 * dpr;
  for (let gi = 0; gi < G; gi++) {
    g.fillStyle = colour(gi); g.beginPath();
    for (let i = 0; i < n; i++) {
      if (groups[i] !== gi) continue;
      const pe = pos[3 * i + 1], a = -pos[3 * i + 2];
      if (!isFinite(pe) || !isFinite(a)) continue;
      const [x] = toPx(0, pe, w, h), y = ay(a);
      g.moveTo(x + r, y); g.arc(x, y, r, 0, 2 * Math.PI);
    }
    g.fill();
  }
}

function drawHealth() {
  const c = $("health"), [w, h] = resize(c), g = c.getContext("2d");
  g.fillStyle = "#10141a"; g.fillRect(0, 0, w, h);
  if (!frame || !frame.state) return;
  const n = frame.n, cw = w / n;
  for (let i = 0; i < n; i++) {
    const a = frame.age ? frame.age[i] : 0, st = frame.state[i];
    g.fillStyle = st === 1 ? "#e0605e" : st === 2 ? "#7b8594" : !isFinite(a) ? "#7b8594" : a < 0.25 ? "#6cc070" : a < 0.6 ? "#e5b454" : "#e08a4e";
    g.fillRect(Math.floor(i * cw), 0, Math.max(1, Math.ceil(cw) - (cw > 3 ? 1 : 0)), h);
  }
}

function redraw() {
  if (dirty) { dirty = false; drawTop(); drawSide(); drawHealth(); }
  requestAnimationFrame(redraw);
}

// --------------------------------------------------------------------------------- the panel

function showScene() {
  $("mission").textContent = `${scene.mission} · ${scene.n} UAVs` + (MODE === "replay" ? " · replay" : "");
  $("role").textContent = MODE === "replay" ? "flight log" : scene.operator ? "operator" : "read-only (no token)";
  $("role").dataset.operator = String(!!scene.operator);
  trail = new Float32Array(scene.n * TRAIL * 3).fill(NaN); trailHead = 0; trailLen = 0;
  if (!view) fit();
  if (window.GeoMap) { GeoMap.scene(scene); dirty = true; }  // the map beside the top view (map.js)
}

function showFrame() {
  const f = frame;
  if (window.GeoMap) GeoMap.frame(f);
  $("phase").textContent = f.phase; $("phase").dataset.phase = f.phase || "";
  const st = $("stage");
  st.dataset.stage = String(f.stage);
  st.textContent = f.stage >= 0 ? `${f.stage + 1}/${f.stage_count} ${f.stage_name}` : "-";
  const sc = scene && f.stage >= 0 ? scene.stages[f.stage] : null;
  $("stagetime").textContent = f.t_s !== null && f.t_s !== undefined ? `t = ${fmt(f.t_s, 1)} s` + (sc ? `, deadline ${fmt(sc.t_deadline, 1)} s` : "") : "";
  const p = f.progress;
  $("progress").dataset.progress = p === null || p === undefined ? "" : String(p);
  $("progress").style.width = `${Math.max(0, Math.min(1, p || 0)) * 100}%`;
  $("paused").textContent = f.paused ? "PAUSED: every vehicle holds" : "";
  document.body.dataset.paused = String(!!f.paused);
  const rows = (f.group_err_m || []).map((e, k) => `<tr><td><span class="swatch" style="background:${colour(k)}"></span>${k === 0 ? "leader" : "group " + k}</td><td data-err="${e}">${fmt(e, e !== null && e < 0.1 ? 4 : 3)}</td></tr>`);
  $("groups").innerHTML = rows.join("");
  const ms = f.min_sep;
  $("minsep").dataset.m = ms ? String(ms.m) : "";
  $("minsep").textContent = ms ? `${fmt(ms.m, 2)} m between ${uavName(ms.uavs[0])} and ${uavName(ms.uavs[1])}` + (scene && ms.m < scene.safety_radius_m ? " (BELOW THE SAFETY RADIUS)" : "") : "-";
  if (f.state) {
    let ok = 0, lost = 0, other = 0;
    for (let i = 0; i < f.n; i++) f.state[i] === 0 ? ok++ : f.state[i] === 1 ? lost++ : other++;
    $("counts").textContent = `${ok} flying, ${lost} lost, ${other} not flying` + (f.max_age_s !== undefined && f.max_age_s !== null ? ` · oldest link ${fmt(f.max_age_s * 1000, 0)} ms` : "");
    if (f.age) {
      const idx = Array.from({ length: f.n }, (_, i) => i).filter((i) => isFinite(f.age[i])).sort((a, b) => f.age[b] - f.age[a]).slice(0, 3);
      $("stalest").textContent = idx.length ? "stalest: " + idx.map((i) => `${i} ${fmt(f.age[i] * 1000, 0)} ms`).join(", ") : "";
    }
  }
  dirty = true;
}

function pushTrail(f) {
  if (!trail || !f.pos || f.n !== scene.n) return;
  const base = trailHead * scene.n * 3;
  trail.set(f.pos, base);
  trailHead = (trailHead + 1) % TRAIL; trailLen = Math.min(TRAIL, trailLen + 1);
}

function trailPoints() {
  if (MODE === "replay") {
    if (!replay || !frame) return null;
    const k1 = frame.k, k0 = Math.max(0, k1 - TRAIL + 1), n = replay.n;
    return { len: k1 - k0 + 1, buf: replay.pos, at: (k, i) => ((k0 + k) * n + i) * 3 };
  }
  if (!trail || !trailLen) return null;
  const n = scene.n, start = (trailHead - trailLen + TRAIL) % TRAIL;
  return { len: trailLen, buf: trail, at: (k, i) => (((start + k) % TRAIL) * n + i) * 3 };
}

function logEvent(ev) {
  const box = $("events");
  const { v, time, seq, kind, t_s, ...rest } = ev;
  const detail = Object.entries(rest).map(([k, x]) => `${k}=${Array.isArray(x) ? "[" + x.map((y) => typeof y === "number" ? y.toFixed(2) : y).join(",") + "]" : x}`).join(" ");
  const line = document.createElement("div");
  line.className = "event"; line.dataset.kind = kind;
  line.textContent = `${t_s !== null && t_s !== undefined ? "t=" + fmt(t_s, 1) + " " : ""}${kind} ${detail}`;
  box.prepend(line);
  while (box.childElementCount > 200) box.lastChild.remove();
}

function showAnswer(a) {
  const el = $("answer");
  el.dataset.ok = String(a.ok); el.dataset.id = a.id || ""; el.dataset.command = a.command || "";
  el.textContent = a.ok ? `${a.command}: ok ${JSON.stringify(a.result)}` : `${a.command || "command"} refused: ${a.error}`;
}

// ------------------------------------------------------------------------------- live: socket

function connect() {
  const token = new URLSearchParams(location.search).get("token");
  const url = `ws://${location.host}/ws` + (token ? `?token=${encodeURIComponent(token)}` : "");
  ws = new WebSocket(url);
  ws.onopen = () => { $("conn").textContent = "connected"; $("conn").dataset.state = "open"; };
  ws.onclose = () => { $("conn").textContent = "disconnected (retrying)"; $("conn").dataset.state = "closed"; setTimeout(connect, 1000); };
  ws.onmessage = (m) => {
    const msg = JSON.parse(m.data);
    if (msg.type === "scene") { scene = msg; showScene(); }
    else if (msg.type === "frame") {
      frame = { ...msg, pos: b64(msg.pos, Float32Array), slot: b64(msg.slot, Float32Array), state: b64(msg.state, Uint8Array), age: b64(msg.age, Float32Array) };
      if (!msg.pos) frame.n = 0;
      pushTrail(frame); showFrame();
      // follow the swarm until the operator zooms or pans: refit when a vehicle leaves the view
      if (frame.pos && (!view || (view.auto !== false && !allInView()))) { fit(); view.auto = true; }
      document.body.dataset.frames = String(Number(document.body.dataset.frames || 0) + 1);
    } else if (msg.type === "event") logEvent(msg.event);
    else if (msg.type === "ack") showAnswer(msg.ack);
    else if (msg.type === "error") showAnswer({ ok: false, command: null, error: msg.error });
  };
}

function send(command, extra = {}) {
  if (!ws || ws.readyState !== 1) { showAnswer({ ok: false, command, error: "not connected" }); return; }
  cmdSeq += 1;
  ws.send(JSON.stringify({ id: `web-${Date.now().toString(36)}-${cmdSeq}`, command, ...extra }));
}

// ------------------------------------------------------------------------------ replay: files

async function loadReplay() {
  const meta = await (await fetch("api/replay/meta.json")).json();
  const buf = await (await fetch("api/replay/data.bin")).arrayBuffer();
  const K = meta.frames, n = meta.n;
  replay = { K, n, t: meta.t, stage: meta.stage_index, pos: new Float32Array(buf, 0, K * n * 3),
    err: new Float32Array(buf, K * n * 12, K * n), alive: new Uint8Array(buf, K * n * 16, K * n), meta };
  scene = meta; showScene();
  $("conn").textContent = "recorded"; $("conn").dataset.state = "replay";
  $("scrub").max = String(K - 1);
  $("replaybox").style.display = "";
  const body = $("deadlines").querySelector("tbody");
  const stages = (meta.summary && meta.summary.stages) || [];
  body.innerHTML = "";
  stages.forEach((st, i) => {
    const tr = document.createElement("tr");
    tr.dataset.stage = String(i); tr.dataset.maxErr = st.max_err_m === null ? "" : String(st.max_err_m);
    tr.dataset.formationErr = st.max_formation_err_m === null || st.max_formation_err_m === undefined ? "" : String(st.max_formation_err_m);
    tr.innerHTML = `<td>${st.name}</td><td>${fmt(st.t_deadline, 2)}</td><td class="maxerr">${fmt(st.max_err_m, 4)}</td><td>${st.worst_uav ?? "-"}</td><td>${fmt(st.max_formation_err_m, 4)}</td>`;
    tr.onclick = () => { const k = meta.stages[i] && meta.stages[i].frame; if (k !== null && k !== undefined) { playing = false; $("play").textContent = "play"; seek(k); } };
    body.appendChild(tr);
  });
  seek(0); fit();
}

function frameAt(k) {
  const R = replay, n = R.n, pos = R.pos.subarray(k * n * 3, (k + 1) * n * 3);
  const err = R.err.subarray(k * n, (k + 1) * n), alive = R.alive.subarray(k * n, (k + 1) * n);
  const s = R.stage[k], st = s >= 0 ? R.meta.stages[s] : null;
  const state = new Uint8Array(n);
  for (let i = 0; i < n; i++) state[i] = alive[i] ? 0 : 1;
  let slot = null;
  if (st && st.targets && st.targets.length === n && isFinite(pos[0])) {
    slot = new Float32Array(n * 3);
    for (let i = 0; i < n; i++) for (let a = 0; a < 3; a++) slot[3 * i + a] = pos[a] + st.targets[i][a];
  }
  const G = Math.max(...R.meta.group) + 1, gerr = new Array(G).fill(null);
  for (let i = 0; i < n; i++) if (alive[i] && isFinite(err[i])) { const g = R.meta.group[i]; gerr[g] = gerr[g] === null ? err[i] : Math.max(gerr[g], err[i]); }
  let best = null;
  if (n <= 1500) {
    for (let i = 0; i < n; i++) {
      if (!alive[i]) continue;
      for (let j = i + 1; j < n; j++) {
        if (!alive[j]) continue;
        const dx = pos[3 * i] - pos[3 * j], dy = pos[3 * i + 1] - pos[3 * j + 1], dz = pos[3 * i + 2] - pos[3 * j + 2];
        const d = dx * dx + dy * dy + dz * dz;
        if (isFinite(d) && (best === null || d < best[0])) best = [d, i, j];
      }
    }
  }
  const t = R.t[k], progress = st ? (t - st.t_start) / Math.max(1e-9, st.t_deadline - st.t_start) : null;
  return { k, n, pos, slot, state, age: null, t_s: t, phase: "replay", stage: s, stage_name: st ? st.name : "",
    stage_count: R.meta.stages.length, progress, paused: false, group_err_m: gerr,
    min_sep: best ? { m: Math.sqrt(best[0]), uavs: [best[1], best[2]] } : null };
}

let playing = false, playT = 0, lastWall = 0;
function seek(k) {
  k = Math.max(0, Math.min(replay.K - 1, k | 0));
  frame = frameAt(k); playT = replay.t[k];
  $("scrub").value = String(k); $("clock").textContent = `t = ${fmt(playT, 1)} s`;
  document.body.dataset.frame = String(k);
  showFrame();
}
function indexAt(t) {
  const T = replay.t; let lo = 0, hi = T.length - 1;
  while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (T[mid] <= t) lo = mid; else hi = mid - 1; }
  return lo;
}
function tick(now) {
  if (playing && replay) {
    const dt = (now - lastWall) / 1000; lastWall = now;
    playT += dt * Number($("speed").value);
    const k = indexAt(playT);
    if (k >= replay.K - 1) { playing = false; $("play").textContent = "play"; }
    if (k !== frame.k) { const t = playT; seek(k); playT = t; }
  }
  requestAnimationFrame(tick);
}

// ----------------------------------------------------------------------------- interactions

function setup() {
  const top = $("top");
  top.addEventListener("wheel", (e) => {
    e.preventDefault(); if (!view) return;
    const [w, h, dpr] = resize(top), f = Math.exp(-e.deltaY * 0.0015);
    const r = top.getBoundingClientRect(), x = (e.clientX - r.left) * dpr, y = (e.clientY - r.top) * dpr;
    const e0 = view.ce + (x - w / 2) / view.scale, n0 = view.cn - (y - h / 2) / view.scale;
    view.scale *= f; view.ce = e0 - (x - w / 2) / view.scale; view.cn = n0 + (y - h / 2) / view.scale;
    view.auto = false; dirty = true;
  }, { passive: false });
  let drag = null;
  top.addEventListener("mousedown", (e) => { drag = [e.clientX, e.clientY]; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (e) => {
    if (!drag || !view) return;
    const dpr = window.devicePixelRatio || 1;
    view.ce -= (e.clientX - drag[0]) * dpr / view.scale; view.cn += (e.clientY - drag[1]) * dpr / view.scale;
    drag = [e.clientX, e.clientY]; view.auto = false; dirty = true;
  });
  top.addEventListener("dblclick", () => { fit(); if (view) view.auto = true; });
  window.addEventListener("resize", () => { dirty = true; });
  $("pause").onclick = () => send("pause");
  $("resume").onclick = () => send("resume");
  $("next").onclick = () => send("next_stage");
  $("land").onclick = () => { if (confirmAbort("land")) send("abort", { action: "land" }); };
  $("rtl").onclick = () => { if (confirmAbort("return to launch")) send("abort", { action: "rtl" }); };
  $("fleet-hold").onclick = () => { if (confirmFleet("hold where it is (its autopilot's hold mode)")) send("hold"); };
  $("fleet-return").onclick = () => { if (confirmFleet("return to launch, each at its own altitude")) send("return"); };
  $("fleet-land").onclick = () => { if (confirmFleet("land where it is")) send("land"); };
  $("fleet-kill").onclick = () => { if (confirmKill()) send("kill", { confirm: "kill" }); };
  $("play").onclick = () => { playing = !playing; lastWall = performance.now(); $("play").textContent = playing ? "pause" : "play"; };
  $("scrub").oninput = () => { seek(Number($("scrub").value)); };
  requestAnimationFrame(redraw);
  if (MODE === "replay") { loadReplay(); requestAnimationFrame(tick); } else connect();
}

function confirmFleet(what) {
  return document.body.dataset.confirm === "no" || window.confirm(`Every vehicle will ${what}?`);
}

function confirmKill() {
  // the motors stop at once: an airborne vehicle falls. Typed, not clicked.
  if (document.body.dataset.confirm === "no") return true;
  const typed = window.prompt("KILL stops every vehicle's motors now: airborne vehicles FALL. Type kill to confirm.");
  return typed !== null && typed.trim().toLowerCase() === "kill";
}

function confirmAbort(what) {
  // a test or a script sets data-confirm="no" to skip the dialog
  return document.body.dataset.confirm === "no" || window.confirm(`Abort the mission: every vehicle will ${what}?`);
}

setup();
