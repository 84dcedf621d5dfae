// trashfleet's operator view: draws what the server pushes on /ws (see planner/view_state.py).
// Coordinates are metres east (x) and south (y) of the grid's north-west corner.
"use strict";

const TEAM_COLOUR = { scout: "#1565c0", cleaner: "#2e7d32" };
const LOST_COLOUR = "#d32f2f";

// Everything the page knows; window.trashfleetView lets a test (or a curious operator) read it.
const view = {
  setup: null, model: null, plan: null, fleet: null, progress: null, alerts: [],
  replay: null, frame: 0, playing: false, messages: 0, connected: false,
};
window.trashfleetView = view;

const $ = (id) => document.getElementById(id);
const canvas = $("map");
const ctx = canvas.getContext("2d");
const tileCache = new Map();

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/ws`);
  ws.onopen = () => { view.connected = true; showStatus(); };
  ws.onclose = () => {
    view.connected = false; showStatus();
    setTimeout(connect, 1000);  // the server restarted or the network blinked: try again
  };
  ws.onmessage = (event) => { receive(JSON.parse(event.data)); };
}

function receive(msg) {
  view.messages += 1;
  if (msg.type === "setup") {
    view.setup = msg; view.model = view.plan = view.fleet = view.progress = null;
    view.alerts = [];
  } else if (msg.type === "alerts") {
    view.alerts = msg.alerts;
  } else if (msg.type === "replay") {
    view.replay = msg; view.frame = 0;
    $("controls").hidden = false;
    $("slider").max = Math.max(0, msg.frames.length - 1);
    const notes = (msg.notes || []).join("; ");
    $("notes").textContent = notes;
  } else {
    view[msg.type] = msg;
  }
  render();
}

function showStatus() {
  const s = $("status");
  s.textContent = view.connected ? "connected" : "disconnected: retrying";
  s.className = view.connected ? "" : "down";
}

// -- what to draw now: the live state, or the replay's current frame ----------------------------
function current() {
  if (!view.replay) {
    const boats = view.fleet ? view.fleet.boats : [];
    return {
      boats, targets: view.plan ? view.plan.targets : [],
      step: view.progress ? view.progress.step : (view.fleet ? view.fleet.step : null),
      steps: view.setup ? view.setup.steps : null,
      ptc: view.progress ? view.progress.ptc : null,
      alerts: view.alerts, counts: view.model ? view.model.counts : null,
      coverage: view.model ? view.model.coverage : null, trash: null,
      total: view.model ? view.model.total : null,
    };
  }
  const frames = view.replay.frames;
  const i = Math.min(view.frame, frames.length - 1);
  const f = frames[i] || { boats: [], step: null };
  const trails = {};
  for (let k = 0; k <= i; k++) {
    for (const b of frames[k].boats) {
      if (b.x === null) continue;
      const t = trails[b.vehicle] || (trails[b.vehicle] = []);
      const last = t[t.length - 1];
      if (!last || last[0] !== b.x || last[1] !== b.y) t.push([b.x, b.y]);
    }
  }
  const boats = f.boats.map((b) => ({
    ...b, trail: trails[b.vehicle] || [], lost: b.present === false,
    connected: b.present !== false, mode: b.present === false ? "out of plan" : "in plan",
  }));
  const targets = f.boats.filter((b) => b.target && b.present !== false)
    .map((b) => ({ vehicle: b.vehicle, team: b.team, x: b.target[0], y: b.target[1] }));
  return {
    boats, targets, step: f.step, steps: view.setup ? view.setup.steps : null, ptc: f.ptc,
    alerts: view.replay.alerts.filter((a) => a.frame <= i), counts: null, coverage: null,
    trash: f.trash, total: f.model_total,
  };
}

// -- drawing ---------------------------------------------------------------------------------
function bounds(now) {
  const s = view.setup;
  if (s && s.grid) {
    const [h, w] = s.grid.shape;
    return [0, 0, w * s.grid.cell_size_m, h * s.grid.cell_size_m];
  }
  let b = null;
  const add = (x, y) => {
    if (x === null || y === null) return;
    b = b ? [Math.min(b[0], x), Math.min(b[1], y), Math.max(b[2], x), Math.max(b[3], y)]
      : [x, y, x, y];
  };
  for (const ring of (s ? s.polygons : [])) for (const [x, y] of ring) add(x, y);
  for (const boat of now.boats) for (const [x, y] of boat.trail || []) add(x, y);
  if (!b) return [0, 0, 100, 100];
  const pad = 20;
  return [b[0] - pad, b[1] - pad, b[2] + pad, b[3] + pad];
}

function render() {
  const now = current();
  drawMap(now);
  showPanel(now);
  if (view.replay) {
    $("slider").value = view.frame;
    $("frame").textContent = `${view.frame + 1} / ${view.replay.frames.length}`;
  }
}

function drawMap(now) {
  const dpr = window.devicePixelRatio || 1;
  const cw = canvas.clientWidth, ch = canvas.clientHeight;
  if (canvas.width !== Math.round(cw * dpr) || canvas.height !== Math.round(ch * dpr)) {
    canvas.width = Math.round(cw * dpr); canvas.height = Math.round(ch * dpr);
  }
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#dfe6ec";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  const [x0, y0, x1, y1] = bounds(now);
  const margin = 24 * dpr;
  const k = Math.min((canvas.width - 2 * margin) / (x1 - x0 || 1),
                     (canvas.height - 2 * margin) / (y1 - y0 || 1));
  const ox = (canvas.width - k * (x1 - x0)) / 2 - k * x0;
  const oy = (canvas.height - k * (y1 - y0)) / 2 - k * y0;
  ctx.setTransform(k, 0, 0, k, ox, oy);  // drawing metres -> canvas pixels
  const px = 1 / k;  // one canvas pixel in metres, for line widths
  const s = view.setup;
  if (s && s.tiles) drawTiles(s.tiles, [x0, y0, x1, y1], k);
  if (s && s.grid) drawGrid(s.grid, now, px);
  if (s) drawOutline(s, px);
  for (const b of now.boats) drawTrail(b, px);
  for (const t of now.targets) drawTarget(t, now.boats, px);
  for (const b of now.boats) drawBoat(b, px);
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  drawScaleBar(k, dpr);
}

function drawGrid(grid, now, px) {
  const [h, w] = grid.shape, c = grid.cell_size_m;
  const mask = grid.mask;
  for (let r = 0; r < h; r++) {
    for (let q = 0; q < w; q++) {
      const water = mask ? mask[r][q] === "1" : true;
      let fill = water ? "#b9d7ee" : "#c8c2b4";
      if (water && now.coverage && !now.coverage[r][q]) fill = "#9aa9b6";
      ctx.fillStyle = fill;
      ctx.fillRect(q * c, r * c, c + px, c + px);  // +px: no hairline gaps between cells
    }
  }
  const heat = [];
  if (now.counts) {
    for (let r = 0; r < h; r++) for (let q = 0; q < w; q++) {
      if (now.counts[r][q] > 0) heat.push([r, q, now.counts[r][q]]);
    }
  } else if (now.trash) {
    for (const [r, q, n] of now.trash) heat.push([r, q, n]);
  }
  const top = Math.max(1, ...heat.map((e) => e[2]));
  for (const [r, q, n] of heat) {
    ctx.fillStyle = `rgba(211,47,47,${(0.25 + 0.7 * n / top).toFixed(3)})`;
    ctx.fillRect(q * c, r * c, c, c);
  }
  ctx.strokeStyle = "rgba(40,60,80,0.12)";
  ctx.lineWidth = px;
  ctx.beginPath();
  for (let r = 0; r <= h; r++) { ctx.moveTo(0, r * c); ctx.lineTo(w * c, r * c); }
  for (let q = 0; q <= w; q++) { ctx.moveTo(q * c, 0); ctx.lineTo(q * c, h * c); }
  ctx.stroke();
}

function ringPath(ring) {
  ring.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  ctx.closePath();
}

function drawOutline(s, px) {
  ctx.lineWidth = 2 * px;
  ctx.strokeStyle = "#0d47a1";
  for (const ring of s.polygons) { ctx.beginPath(); ringPath(ring); ctx.stroke(); }
  ctx.strokeStyle = "#5d4037";
  ctx.fillStyle = "rgba(120,100,80,0.35)";
  for (const ring of s.holes) { ctx.beginPath(); ringPath(ring); ctx.fill(); ctx.stroke(); }
}

function drawTrail(b, px) {
  const t = b.trail || [];
  if (t.length < 2) return;
  ctx.strokeStyle = TEAM_COLOUR[b.team] || "#555";
  ctx.globalAlpha = 0.55;
  ctx.lineWidth = 2 * px;
  ctx.beginPath();
  t.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  ctx.stroke();
  ctx.globalAlpha = 1;
}

function drawTarget(t, boats, px) {
  const colour = TEAM_COLOUR[t.team] || "#555";
  const r = 6 * px;
  ctx.strokeStyle = colour;
  ctx.lineWidth = 2 * px;
  ctx.beginPath();
  ctx.moveTo(t.x - r, t.y - r); ctx.lineTo(t.x + r, t.y + r);
  ctx.moveTo(t.x - r, t.y + r); ctx.lineTo(t.x + r, t.y - r);
  ctx.stroke();
  const boat = boats.find((b) => b.vehicle === t.vehicle);
  if (boat && boat.x !== null) {
    ctx.setLineDash([4 * px, 4 * px]);
    ctx.lineWidth = px;
    ctx.beginPath(); ctx.moveTo(boat.x, boat.y); ctx.lineTo(t.x, t.y); ctx.stroke();
    ctx.setLineDash([]);
  }
}

function drawBoat(b, px) {
  if (b.x === null || b.y === null) return;
  const down = b.lost || b.connected === false;
  const size = 9 * px;
  ctx.save();
  ctx.translate(b.x, b.y);
  if (down) {  // a lost boat: a red ring around its last known position
    ctx.strokeStyle = LOST_COLOUR; ctx.lineWidth = 3 * px;
    ctx.beginPath(); ctx.arc(0, 0, 2 * size, 0, 2 * Math.PI); ctx.stroke();
  }
  ctx.rotate(((b.heading || 0) * Math.PI) / 180);
  ctx.fillStyle = down ? "#9e9e9e" : (TEAM_COLOUR[b.team] || "#555");
  ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.5 * px;
  ctx.beginPath();
  ctx.moveTo(0, -size); ctx.lineTo(0.6 * size, 0.8 * size); ctx.lineTo(-0.6 * size, 0.8 * size);
  ctx.closePath(); ctx.fill(); ctx.stroke();
  ctx.restore();
  ctx.fillStyle = "#1d2733";
  ctx.font = `${12 * px}px system-ui, sans-serif`;
  ctx.fillText(b.vehicle, b.x + 1.3 * size, b.y - 0.6 * size);
}

function drawScaleBar(k, dpr) {
  const want = 120 * dpr / k;  // metres in ~120 px
  const nice = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000]
    .reduce((a, b) => (b <= want ? b : a), 1);
  const len = nice * k;
  const x = 16 * dpr, y = canvas.height - 16 * dpr;
  ctx.strokeStyle = "#1d2733"; ctx.lineWidth = 2 * dpr;
  ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(x + len, y);
  ctx.moveTo(x, y - 5 * dpr); ctx.lineTo(x, y); ctx.moveTo(x + len, y - 5 * dpr);
  ctx.lineTo(x + len, y); ctx.stroke();
  ctx.fillStyle = "#1d2733"; ctx.font = `${12 * dpr}px system-ui, sans-serif`;
  ctx.fillText(nice >= 1000 ? `${nice / 1000} km` : `${nice} m`, x + len + 6 * dpr, y);
}

// -- local XYZ tiles (optional): placed with the server's lon/lat -> metres affine map ----------
function drawTiles(t, box, k) {
  if (!t.zooms || !t.zooms.length) return;
  // invert x = a lon + b lat + c, y = d lon + e lat + f for the drawing's corners
  const det = t.a * t.e - t.b * t.d;
  const lonlat = (x, y) => [(t.e * (x - t.c) - t.b * (y - t.f)) / det,
                            (-t.d * (x - t.c) + t.a * (y - t.f)) / det];
  const [lonW, latN] = lonlat(box[0], box[1]);
  const [lonE, latS] = lonlat(box[2], box[3]);
  const metresPerDegLon = Math.hypot(t.a, t.d);
  const tileX = (lon, z) => ((lon + 180) / 360) * 2 ** z;
  const tileY = (lat, z) => {
    const r = (lat * Math.PI) / 180;
    return ((1 - Math.log(Math.tan(r) + 1 / Math.cos(r)) / Math.PI) / 2) * 2 ** z;
  };
  const lonOf = (x, z) => (x / 2 ** z) * 360 - 180;
  const latOf = (y, z) => (Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / 2 ** z))) * 180) / Math.PI;
  // the highest zoom whose 256 px tiles are not drawn smaller than ~128 px
  let z = t.zooms[0];
  for (const zz of t.zooms) if ((360 / 2 ** zz) * metresPerDegLon * k >= 128) z = zz;
  const xs = [Math.floor(tileX(lonW, z)), Math.floor(tileX(lonE, z))];
  const ys = [Math.floor(tileY(latN, z)), Math.floor(tileY(latS, z))];
  if ((xs[1] - xs[0] + 1) * (ys[1] - ys[0] + 1) > 400) return;  // far too many: skip
  for (let x = xs[0]; x <= xs[1]; x++) {
    for (let y = ys[0]; y <= ys[1]; y++) {
      const key = `${z}/${x}/${y}`;
      let img = tileCache.get(key);
      if (!img) {
        img = new Image(); img.onload = () => render(); img.src = `tiles/${key}.png`;
        tileCache.set(key, img);
      }
      if (!img.complete || !img.naturalWidth) continue;
      const [lw, ln, le, ls] = [lonOf(x, z), latOf(y, z), lonOf(x + 1, z), latOf(y + 1, z)];
      const px0 = t.a * lw + t.b * ln + t.c, py0 = t.d * lw + t.e * ln + t.f;
      const px1 = t.a * le + t.b * ls + t.c, py1 = t.d * le + t.e * ls + t.f;
      ctx.globalAlpha = 0.85;
      ctx.drawImage(img, px0, py0, px1 - px0, py1 - py0);
      ctx.globalAlpha = 1;
    }
  }
}

// -- the side panel and the header --------------------------------------------------------------
function showPanel(now) {
  const s = view.setup;
  $("site").textContent = s ? s.site : "trashfleet";
  $("mode").textContent = view.replay ? "replay" : (s ? "live" : "waiting for the mission");
  $("step").textContent = `step ${now.step === null || now.step === undefined ? "-" : now.step + 1}`
    + (now.steps ? ` / ${now.steps}` : "");
  $("ptc").textContent = `PTC ${typeof now.ptc === "number" ? now.ptc.toFixed(1) + " %" : "-"}`;
  $("model-total").textContent = now.total === null || now.total === undefined ? ""
    : `model: ${now.total} items`;
  const body = $("boats").tBodies[0];
  body.textContent = "";
  for (const b of now.boats) {
    const tr = document.createElement("tr");
    tr.id = `boat-${b.vehicle}`;
    const down = b.lost || b.connected === false;
    tr.className = down ? "lost" : (["MANUAL", "ACRO", "STEERING", "AUTO", "RTL", "SMART_RTL"]
      .includes(b.mode) ? "manual" : "");
    tr.dataset.x = b.x; tr.dataset.y = b.y; tr.dataset.lost = String(down);
    const cells = [b.vehicle, b.team, b.mode ?? "-",
      b.armed === undefined || b.armed === null ? "-" : (b.armed ? "yes" : "no"),
      down ? "LOST" : "up", typeof b.battery === "number" ? `${b.battery.toFixed(0)} %` : "-"];
    for (const c of cells) {
      const td = document.createElement("td"); td.textContent = c; tr.appendChild(td);
    }
    body.appendChild(tr);
  }
  const list = $("alerts");
  list.textContent = "";
  for (const a of now.alerts.slice(-30).reverse()) {
    const li = document.createElement("li");
    li.className = a.kind;
    li.textContent = (a.step === null || a.step === undefined ? "" : `step ${a.step + 1}: `)
      + a.text;
    list.appendChild(li);
  }
}

// -- replay controls ------------------------------------------------------------------------
let timer = null;
function setPlaying(on) {
  view.playing = on;
  $("play").textContent = on ? "Pause" : "Play";
  clearInterval(timer);
  timer = null;
  if (!on || !view.replay) return;
  const rate = Number($("speed").value);
  timer = setInterval(() => {
    if (view.frame >= view.replay.frames.length - 1) { setPlaying(false); return; }
    view.frame += 1;
    render();
  }, 1000 / rate);
}
$("play").onclick = () => {
  if (view.replay && view.frame >= view.replay.frames.length - 1) view.frame = 0;
  setPlaying(!view.playing);
};
$("speed").onchange = () => { if (view.playing) setPlaying(true); };
$("slider").oninput = (e) => { view.frame = Number(e.target.value); render(); };
window.addEventListener("resize", render);

connect();
render();
