// mpc-track situation display: plain JavaScript and canvas, no library, nothing from the network
// but this page's own server. One model for both modes: the run log's lines (samples, events), the
// simulated fleet's truth rows and, live, the boats' telemetry; a cursor time picks what is drawn
// (live: now; recording: the slider).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const CHI2_2DOF_95 = 5.991464547107979;  // P(chi^2_2 <= c) = 0.95: the 95 % ellipse of a 2-D Gaussian
const WGS84_A = 6378137.0, WGS84_E2 = 6.69437999014e-3;
const TRAIL_POINTS = 600, MAX_EVENTS_SHOWN = 300, MAX_EDGE_SERIES = 12;

const S = {
  mode: null, header: null, samples: [], events: [], truth: [], telemetry: null, trails: new Map(),
  canControl: false, capacityWh: 1, radiusM: null, cursor: null, playing: false, speed: 20,
  view: { cx: 0, cy: 0, k: 1, auto: true }, dirty: true, frameMs: [], lastTableDraw: 0, shownEvents: -1,
  water: null, drawn: { water: 0, tags: [] }, ended: null,
};
window.mpcTrack = { state: S, frameMs: S.frameMs, edgeLengths: () => edgeRows(current()),
                   positions: () => current().boats.map((b) => b.position), tags: () => tagsAt(current()),
                   // the map's commonest colour "r,g,b" in the 5 x 5 pixels at an ENU point (for tests of
                   // what is drawn: a grid line or a track crossing the point does not change it)
                   colourAt: (p) => {
                     const [x, y] = toScreen(p), dpr = window.devicePixelRatio || 1, counts = new Map();
                     const d = ctx.getImageData(Math.round(x * dpr) - 2, Math.round(y * dpr) - 2, 5, 5).data;
                     for (let i = 0; i < d.length; i += 4) { const k = `${d[i]},${d[i + 1]},${d[i + 2]}`; counts.set(k, (counts.get(k) || 0) + 1); }
                     return [...counts].sort((a, b) => b[1] - a[1])[0][0];
                   },
                   viewCorners: () => [toWorld(0, mapCanvas.clientHeight), toWorld(mapCanvas.clientWidth, 0)] };

// --- the connection -----------------------------------------------------------------------------
function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${location.host}/ws` + (TOKEN ? `?token=${encodeURIComponent(TOKEN)}` : ""));
  ws.onmessage = (m) => { receive(JSON.parse(m.data)); S.dirty = true; };
  ws.onopen = () => setText("connection", "connected", "good");
  ws.onclose = () => {
    setText("connection", "offline", "bad");
    if (S.mode !== "recording" && !S.ended) setTimeout(connect, 1000);  // the service may come back
  };
}

function receive(msg) {
  switch (msg.type) {
    case "hello":
      Object.assign(S, { mode: msg.mode, header: msg.header, samples: msg.samples, events: msg.events,
                         truth: msg.truth, canControl: msg.can_control, capacityWh: msg.battery_capacity_wh,
                         radiusM: msg.radius_m, water: msg.water || null, shownEvents: -1 });
      S.trails = new Map();
      setupMode();
      break;
    case "header": S.header = msg.header; break;
    case "sample": S.samples.push(msg.record); break;
    case "event": S.events.push(msg.record); break;
    case "ended": S.ended = msg; showEnded(msg); break;
    case "telemetry":
      S.telemetry = msg;
      for (const row of msg.truth) S.truth.push(row);
      for (const b of msg.boats) {
        if (!b.position_enu_m) continue;
        const trail = S.trails.get(b.sysid) || [];
        trail.push(b.position_enu_m);
        if (trail.length > TRAIL_POINTS) trail.shift();
        S.trails.set(b.sysid, trail);
      }
      break;
  }
}

// The run is over and scored; the server closes next. The report (self-contained HTML) comes whole
// in the message and is kept as a blob, so its link still opens once the server is gone.
function showEnded(msg) {
  const el = document.getElementById("ended");
  el.textContent = "run ended · ";
  if (msg.report) {
    const url = URL.createObjectURL(new Blob([msg.report.html], { type: "text/html" }));
    const open = Object.assign(document.createElement("a"), { href: url, target: "_blank", id: "report-link",
                                                              textContent: "mission report" });
    const save = Object.assign(document.createElement("a"), { href: url, download: msg.report.name,
                                                              textContent: "save" });
    open.title = `${msg.directory}/${msg.report.name}`;
    el.append(open, save);
  } else {
    const code = document.createElement("code");
    code.textContent = msg.command;
    el.append("its report: ", code);
  }
  el.hidden = false;
}

function setupMode() {
  const live = S.mode === "live";
  setText("mode", live ? "live" : "recording " + (S.header && S.header.run && S.header.run.runtime || ""));
  setText("access", S.mode === "recording" ? "replay" :
          S.canControl ? "controls unlocked" : "read-only (open the address with ?token=… to steer)");
  document.getElementById("controls").hidden = !(live && S.canControl);
  document.getElementById("playback").hidden = live;
  document.getElementById("radius-label").textContent = S.radiusM ? "radius m" : "scale ×";
  if (!live) {
    const times = S.samples.map((r) => r.t_s).concat(S.truth.map((r) => r.t_s));
    const slider = document.getElementById("slider");
    slider.min = Math.min(...times); slider.max = Math.max(...times);
    slider.value = slider.min;
    S.cursor = +slider.min;
  }
  buildBoatTable();
  setupFollow();
}

// --- what is shown at the cursor -------------------------------------------------------------------
function lastAtOrBefore(rows, t) {
  let lo = 0, hi = rows.length - 1, found = -1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (rows[mid].t_s <= t) { found = mid; lo = mid + 1; } else hi = mid - 1;
  }
  return found;
}

function truthAt(t) {
  const i = lastAtOrBefore(S.truth, t);
  if (i < 0) return null;
  const a = S.truth[i], b = S.truth[i + 1];
  if (!b) return a;
  const w = (t - a.t_s) / (b.t_s - a.t_s);
  const mix = (p, q) => [p[0] + w * (q[0] - p[0]), p[1] + w * (q[1] - p[1])];
  return { ...a, t_s: t, target_enu_m: mix(a.target_enu_m, b.target_enu_m),
           boats_enu_m: a.boats_enu_m.map((p, k) => mix(p, b.boats_enu_m[k])) };
}

function cursorTime() {
  if (S.mode === "recording") return S.cursor;
  if (S.telemetry && S.telemetry.t_s !== null) return S.telemetry.t_s;
  return S.samples.length ? S.samples[S.samples.length - 1].t_s : 0;
}

function current() {
  const t = cursorTime();
  const iSample = lastAtOrBefore(S.samples, t);
  const sample = iSample >= 0 ? S.samples[iSample] : null;
  const truth = S.truth.length ? truthAt(t) : null;
  const n = S.header ? S.header.tracker.formation.n : (S.telemetry ? S.telemetry.boats.length : 0);
  const sysids = (S.header && S.header.run && S.header.run.sysids) || [...Array(n).keys()].map((k) => k + 1);
  const operator = S.mode === "live" && S.telemetry ? S.telemetry.operator
    : { paused: false, released: [], overrides: (sample && sample.overrides) || { alpha: null, scale: 1 } };
  const boats = sysids.map((sysid, k) => {
    const b = { sysid, index: k, position: null, heading: null, mode: "–", armed: null, link: "–", batteryPct: null };
    if (S.mode === "live" && S.telemetry) {
      const m = S.telemetry.boats[k];
      Object.assign(b, { position: m.position_enu_m, heading: m.heading_rad, mode: m.mode || "–", armed: m.armed,
                         link: !m.heard ? "silent" : m.lost ? "lost" : "ok", batteryPct: m.battery_pct,
                         trail: S.trails.get(sysid) || [] });
    } else {
      if (sample) {
        b.position = sample.fleet.positions[k]; b.heading = sample.fleet.headings_rad[k];
        b.batteryPct = 100 * sample.fleet.battery_wh[k] / S.capacityWh;
        b.link = sample.fleet.alive[k] ? "in plan" : "out";
      }
      if (truth) {
        b.position = truth.boats_enu_m[k];
        if (truth.headings_rad) b.heading = truth.headings_rad[k];
        if (truth.modes) b.mode = truth.modes[k];
        if (truth.armed) b.armed = truth.armed[k];
        if (truth.battery_wh) b.batteryPct = 100 * truth.battery_wh[k] / S.capacityWh;
      }
      b.trail = recordedTrail(k, t);
    }
    if (sample && !sample.commands.hold[k]) b.waypoint = sample.commands.waypoints[k];
    if (sample && sample.service && sample.service.planned_enu_m) b.planned = sample.service.planned_enu_m[k];
    b.released = operator.released.includes(sysid);
    b.alpha = operator.overrides.alpha ? operator.overrides.alpha[k] : configuredAlpha(k);
    return b;
  });
  return { t, sample, iSample, truth, boats, operator };
}

function configuredAlpha(k) {
  if (!S.header) return null;
  const a = S.header.tracker.planner.alpha;
  return Array.isArray(a) ? a[k] : a;
}

function recordedTrail(k, t) {
  const rows = S.truth.length ? S.truth : S.samples;
  const end = lastAtOrBefore(rows, t);
  const trail = [];
  for (let i = Math.max(0, end - TRAIL_POINTS); i <= end; i++) {
    trail.push(S.truth.length ? rows[i].boats_enu_m[k] : rows[i].fleet.positions[k]);
  }
  return trail;
}

function formationEdges(scale) {
  if (!S.header) return [];
  const f = S.header.tracker.formation;
  return f.edges.map((e, m) => ({ i: e[0], j: e[1], desired: f.distances[m] * scale }));
}

function edgeRows(c) {
  const scale = c.operator.overrides.scale || 1;
  return formationEdges(scale).map((e) => {
    const p = c.boats[e.i].position, q = c.boats[e.j].position;
    const measured = p && q ? Math.hypot(p[0] - q[0], p[1] - q[1]) : null;
    return { ...e, a: c.boats[e.i].sysid, b: c.boats[e.j].sysid, measured,
             error: measured === null ? null : Math.abs(measured - e.desired) };
  });
}

// --- the map --------------------------------------------------------------------------------------
const mapCanvas = document.getElementById("map");
const ctx = mapCanvas.getContext("2d");

function toScreen(p) {
  const v = S.view;
  return [mapCanvas.clientWidth / 2 + (p[0] - v.cx) * v.k, mapCanvas.clientHeight / 2 - (p[1] - v.cy) * v.k];
}
function toWorld(x, y) {
  const v = S.view;
  return [v.cx + (x - mapCanvas.clientWidth / 2) / v.k, v.cy - (y - mapCanvas.clientHeight / 2) / v.k];
}

function fitView(c) {
  const pts = c.boats.map((b) => b.position).filter(Boolean);
  const e = c.sample && c.sample.estimate.position;
  if (e) pts.push(e);
  if (c.truth) pts.push(c.truth.target_enu_m);
  for (const t of tagsAt(c)) {  // every tag heard: the operator sees the ones to choose from
    const p = t.estimate && t.estimate.valid && t.estimate.position;
    if (p && p.every(Number.isFinite)) pts.push(p);
  }
  if (!pts.length) return;
  const xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
  const span = Math.max(x1 - x0, y1 - y0, 60) * 1.5;
  Object.assign(S.view, { cx: (x0 + x1) / 2, cy: (y0 + y1) / 2,
                          k: Math.min(mapCanvas.clientWidth, mapCanvas.clientHeight) / span });
}

function niceStep(raw) {
  const p = Math.pow(10, Math.floor(Math.log10(raw)));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

function sizeCanvas(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.round(canvas.clientWidth * dpr), h = Math.round(canvas.clientHeight * dpr);
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  return g;
}

function boatColour(k, n) { return `hsl(${(k * 137.508) % 360}, 70%, ${n > 20 ? 40 : 38}%)`; }

function errorColour(error, desired) {
  const x = Math.min(1, error / Math.max(2, 0.2 * desired));  // green: on spec; red: 20 % off or more
  return `hsl(${120 * (1 - x)}, 80%, 40%)`;
}

function drawMap(c) {
  const g = sizeCanvas(mapCanvas);
  const W = mapCanvas.clientWidth, H = mapCanvas.clientHeight;
  if (S.view.auto) fitView(c);
  g.clearRect(0, 0, W, H);
  drawWater(g, W, H);
  // metric grid
  const step = niceStep(80 / S.view.k);
  const [wx0, wy1] = toWorld(0, 0), [wx1, wy0] = toWorld(W, H);
  g.strokeStyle = "#d5e3ee"; g.lineWidth = 1; g.beginPath();
  for (let x = Math.ceil(wx0 / step) * step; x <= wx1; x += step) { const [sx] = toScreen([x, 0]); g.moveTo(sx, 0); g.lineTo(sx, H); }
  for (let y = Math.ceil(wy0 / step) * step; y <= wy1; y += step) { const [, sy] = toScreen([0, y]); g.moveTo(0, sy); g.lineTo(W, sy); }
  g.stroke();
  const n = c.boats.length;
  // trails
  g.lineWidth = 1.2;
  c.boats.forEach((b, k) => {
    if (!b.trail || b.trail.length < 2) return;
    g.strokeStyle = boatColour(k, n); g.globalAlpha = 0.45; g.beginPath();
    b.trail.forEach((p, i) => { const [x, y] = toScreen(p); i ? g.lineTo(x, y) : g.moveTo(x, y); });
    g.stroke(); g.globalAlpha = 1;
  });
  // formation edges coloured by their error
  g.lineWidth = 2;
  for (const e of edgeRows(c)) {
    if (e.measured === null) continue;
    const [x0, y0] = toScreen(c.boats[e.i].position), [x1, y1] = toScreen(c.boats[e.j].position);
    g.strokeStyle = errorColour(e.error, e.desired); g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
  }
  // the true target and its track
  if (S.truth.length && c.truth) {
    const end = lastAtOrBefore(S.truth, c.t);
    g.strokeStyle = "#555"; g.setLineDash([4, 4]); g.lineWidth = 1; g.beginPath();
    for (let i = 0; i <= end; i++) { const [x, y] = toScreen(S.truth[i].target_enu_m); i ? g.lineTo(x, y) : g.moveTo(x, y); }
    g.stroke(); g.setLineDash([]);
    star(g, toScreen(c.truth.target_enu_m), 7, "#222");
  }
  // the estimate: track, 95 % ellipse, point
  g.strokeStyle = "#c2185b"; g.lineWidth = 1.5; g.beginPath();
  let started = false;
  for (let i = 0; i <= c.iSample; i++) {
    const p = S.samples[i].estimate.position;
    if (!p) continue;
    const [x, y] = toScreen(p);
    started ? g.lineTo(x, y) : g.moveTo(x, y); started = true;
  }
  g.stroke();
  const est = c.sample && c.sample.estimate;
  if (est && est.position) {
    if (est.covariance) ellipse(g, est.position, est.covariance, "#c2185b");
    const [x, y] = toScreen(est.position);
    g.fillStyle = "#c2185b"; g.beginPath(); g.arc(x, y, 4, 0, 2 * Math.PI); g.fill();
  }
  drawTags(g, c);
  // boats: planned position, waypoint, hull at heading, label
  const size = Math.max(7, Math.min(16, 2.5 * S.view.k));
  c.boats.forEach((b, k) => {
    if (!b.position) return;
    const colour = boatColour(k, n);
    const [x, y] = toScreen(b.position);
    if (b.waypoint) {
      const [wx, wy] = toScreen(b.waypoint);
      g.strokeStyle = colour; g.setLineDash([3, 3]); g.lineWidth = 1;
      g.beginPath(); g.moveTo(x, y); g.lineTo(wx, wy); g.stroke(); g.setLineDash([]);
      g.beginPath(); g.moveTo(wx - 4, wy - 4); g.lineTo(wx + 4, wy + 4); g.moveTo(wx - 4, wy + 4); g.lineTo(wx + 4, wy - 4); g.stroke();
    }
    if (b.planned) {
      const [px, py] = toScreen(b.planned);
      g.strokeStyle = colour; g.lineWidth = 1.2; g.beginPath(); g.arc(px, py, 5, 0, 2 * Math.PI); g.stroke();
    }
    const h = b.heading || 0;  // ENU: 0 = east, counter-clockwise; the screen's y points down
    g.save(); g.translate(x, y); g.rotate(-h);
    g.fillStyle = b.released ? "#999" : colour; g.strokeStyle = b.link === "lost" ? "#b00020" : "#fff";
    g.lineWidth = b.link === "lost" ? 2.5 : 1;
    g.beginPath(); g.moveTo(size, 0); g.lineTo(-size * 0.6, size * 0.55); g.lineTo(-size * 0.6, -size * 0.55); g.closePath();
    g.fill(); g.stroke(); g.restore();
    if (n <= 20 || S.view.k > 2) {
      g.fillStyle = "#1d2330"; g.font = "11px system-ui, sans-serif";
      const pct = b.batteryPct === null || b.batteryPct === undefined ? "" : ` ${b.batteryPct.toFixed(0)}%`;
      const label = n <= 12 ? `${b.sysid} ${b.mode}${b.armed ? "" : " disarmed"}${pct}${b.link === "lost" ? " LOST" : ""}` : `${b.sysid}`;
      g.fillText(label, x + size + 3, y - 3);
    }
  });
  drawScaleBar(g, W, H);
}

function star(g, [x, y], r, colour) {
  g.fillStyle = colour; g.beginPath();
  for (let i = 0; i < 10; i++) {
    const a = -Math.PI / 2 + i * Math.PI / 5, rr = i % 2 ? r * 0.45 : r;
    i ? g.lineTo(x + rr * Math.cos(a), y + rr * Math.sin(a)) : g.moveTo(x + rr * Math.cos(a), y + rr * Math.sin(a));
  }
  g.closePath(); g.fill();
}

// 95 % ellipse of the position block P[:2,:2]: semi-axes sqrt(c * lambda_i) along P's eigenvectors.
function ellipse(g, centre, P, colour) {
  const a = P[0][0], b = P[0][1], d = P[1][1];
  const mean = (a + d) / 2, diff = Math.sqrt(((a - d) / 2) ** 2 + b * b);
  const l1 = Math.max(0, mean + diff), l2 = Math.max(0, mean - diff);
  const angle = 0.5 * Math.atan2(2 * b, a - d);
  const [x, y] = toScreen(centre);
  g.strokeStyle = colour; g.lineWidth = 1.5; g.setLineDash([5, 3]);
  g.beginPath();
  g.ellipse(x, y, Math.sqrt(CHI2_2DOF_95 * l1) * S.view.k, Math.sqrt(CHI2_2DOF_95 * l2) * S.view.k, -angle, 0, 2 * Math.PI);
  g.stroke(); g.setLineDash([]);
}

function drawScaleBar(g, W, H) {
  const metres = niceStep(120 / S.view.k), px = metres * S.view.k;
  const x0 = 14, y0 = H - 18;
  g.strokeStyle = "#1d2330"; g.lineWidth = 2;
  g.beginPath(); g.moveTo(x0, y0 - 5); g.lineTo(x0, y0); g.lineTo(x0 + px, y0); g.lineTo(x0 + px, y0 - 5); g.stroke();
  g.fillStyle = "#1d2330"; g.font = "12px system-ui, sans-serif";
  g.fillText(metres >= 1000 ? `${metres / 1000} km` : `${metres} m`, x0 + px / 2 - 14, y0 - 7);
  g.fillText("N ↑", W - 34, H - 12);
}

// ENU metres around the mission origin -> latitude, longitude (degrees) on WGS84, to first order
// (meridian and prime-vertical radii of curvature at the origin): within millimetres over the
// few kilometres of a mission.
function enuToGeodetic(east, north) {
  const origin = S.header && S.header.run && S.header.run.origin;
  if (!origin) return null;
  const phi = origin[0] * Math.PI / 180, s2 = Math.sin(phi) ** 2;
  const M = WGS84_A * (1 - WGS84_E2) / Math.pow(1 - WGS84_E2 * s2, 1.5), N = WGS84_A / Math.sqrt(1 - WGS84_E2 * s2);
  return [origin[0] + (north / M) * 180 / Math.PI, origin[1] + (east / (N * Math.cos(phi))) * 180 / Math.PI];
}

// --- plots ------------------------------------------------------------------------------------------
function plot(id, series, opts = {}) {
  const canvas = document.getElementById(id);
  const g = sizeCanvas(canvas);
  const W = canvas.clientWidth, H = canvas.clientHeight, L = 42, R = 6, T = 6, B = 16;
  g.clearRect(0, 0, W, H);
  let x0 = Infinity, x1 = -Infinity, y0 = opts.zero ? 0 : Infinity, y1 = -Infinity;
  for (const s of series) for (const [x, y] of s.pts) {
    if (y === null || !isFinite(y)) continue;
    x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y);
  }
  if (!isFinite(x0) || !isFinite(y1)) { g.fillStyle = "#888"; g.fillText("no data yet", W / 2 - 25, H / 2); return; }
  if (x1 === x0) x1 = x0 + 1;
  if (y1 === y0) { y1 += 1; y0 -= opts.zero ? 0 : 1; }
  const sx = (x) => L + (x - x0) / (x1 - x0) * (W - L - R), sy = (y) => H - B - (y - y0) / (y1 - y0) * (H - T - B);
  g.font = "10px system-ui, sans-serif"; g.fillStyle = "#555"; g.strokeStyle = "#e2e6ea"; g.lineWidth = 1;
  const ys = niceStep((y1 - y0) / 4), xs = niceStep((x1 - x0) / 5);
  for (let y = Math.ceil(y0 / ys) * ys; y <= y1; y += ys) {
    g.beginPath(); g.moveTo(L, sy(y)); g.lineTo(W - R, sy(y)); g.stroke(); g.fillText(+y.toPrecision(4), 2, sy(y) + 3);
  }
  for (let x = Math.ceil(x0 / xs) * xs; x <= x1; x += xs) g.fillText(`${+x.toPrecision(4)} s`, sx(x) - 10, H - 3);
  for (const s of series) {
    g.strokeStyle = s.colour; g.lineWidth = s.width || 1.3; g.setLineDash(s.dash || []); g.beginPath();
    let pen = false;
    for (const [x, y] of s.pts) {
      if (y === null || !isFinite(y)) { pen = false; continue; }
      pen ? g.lineTo(sx(x), sy(y)) : g.moveTo(sx(x), sy(y)); pen = true;
    }
    g.stroke();
  }
  g.setLineDash([]);
  const named = series.filter((s) => s.name);
  if (named.length && named.length <= 6) named.forEach((s, i) => {
    g.fillStyle = s.colour; g.fillText(s.name, W - R - 110, T + 10 + 11 * i);
  });
}

function drawPlots(c) {
  const rows = S.samples.slice(0, c.iSample + 1);
  const n = c.boats.length;
  // inter-boat distances (the formation's edges) and the desired ones
  const edges = formationEdges(1);
  const dist = (r, e) => Math.hypot(r.fleet.positions[e.i][0] - r.fleet.positions[e.j][0],
                                    r.fleet.positions[e.i][1] - r.fleet.positions[e.j][1]);
  const scaleOf = (r) => (r.overrides ? r.overrides.scale : 1);
  let series;
  if (edges.length <= MAX_EDGE_SERIES) {
    series = edges.map((e, m) => ({ name: `${c.boats[e.i].sysid}–${c.boats[e.j].sysid}`, colour: boatColour(m, edges.length),
                                    pts: rows.map((r) => [r.t_s, dist(r, e)]) }));
  } else {  // a large fleet: the spread of its edges' errors
    const stats = rows.map((r) => { const v = edges.map((e) => dist(r, e) - e.desired * scaleOf(r)).sort((a, b) => a - b);
                                    return [r.t_s, v[0], v[v.length >> 1], v[v.length - 1]]; });
    series = ["min", "median", "max"].map((name, q) => ({ name: `${name} error`, colour: ["#1565c0", "#2e7d32", "#c62828"][q],
                                                          pts: stats.map((s) => [s[0], s[q + 1]]) }));
  }
  if (edges.length <= MAX_EDGE_SERIES) {
    const desired = [...new Set(edges.map((e) => e.desired))];
    for (const d of desired) series.push({ colour: "#888", dash: [4, 3], width: 1, pts: rows.map((r) => [r.t_s, d * scaleOf(r)]) });
  }
  plot("plot-distances", series);
  // estimation: sqrt(trace P) of the position, sqrt(trace CRLB), and the error against the truth
  const sigma = (r) => { const P = r.estimate.covariance; return P && r.estimate.valid ? Math.sqrt(P[0][0] + P[1][1]) : null; };
  const est = [{ name: "√tr P", colour: "#c2185b", pts: rows.map((r) => [r.t_s, sigma(r)]) },
               { name: "√tr CRLB", colour: "#1565c0", pts: rows.map((r) => [r.t_s, r.estimate.crlb_m]) }];
  if (S.truth.length) {
    est.push({ name: "error", colour: "#222", pts: rows.map((r) => {
      const tr = truthAt(r.t_s), p = r.estimate.position;
      return [r.t_s, tr && p ? Math.hypot(p[0] - tr.target_enu_m[0], p[1] - tr.target_enu_m[1]) : null]; }) });
  }
  document.getElementById("caption-error").textContent = S.truth.length ? "estimation error vs √tr P and √tr CRLB, m" : "estimation √tr P vs √tr CRLB, m";
  plot("plot-error", est, { zero: true });
  // energy used per boat
  const first = rows.length ? rows[0].fleet.battery_wh : null;
  plot("plot-energy", c.boats.map((b, k) => ({ name: n <= 6 ? `boat ${b.sysid}` : null, colour: boatColour(k, n),
                                              pts: rows.map((r) => [r.t_s, first[k] - r.fleet.battery_wh[k]]) })), { zero: true });
  plot("plot-lag", [
    { name: "loop lag", colour: "#6a1b9a", pts: rows.map((r) => [r.t_s, r.service ? r.service.loop_lag_ms : null]) },
    { name: "sample latency", colour: "#ef6c00", pts: rows.map((r) => [r.t_s, r.service ? r.service.latency_ms : null]) },
  ], { zero: true });
}

// --- the side panel -----------------------------------------------------------------------------------
function setText(id, text, cls) {
  const el = document.getElementById(id);
  if (el.textContent !== text) el.textContent = text;
  if (cls !== undefined) el.className = cls;
}

function buildBoatTable() {
  const body = document.querySelector("#boats tbody");
  body.innerHTML = "";
  const n = S.header ? S.header.tracker.formation.n : (S.telemetry ? S.telemetry.boats.length : 0);
  const sysids = (S.header && S.header.run && S.header.run.sysids) || [...Array(n).keys()].map((k) => k + 1);
  const steer = S.mode === "live" && S.canControl;
  sysids.forEach((sysid, k) => {
    const tr = document.createElement("tr");
    tr.dataset.sysid = sysid;
    tr.innerHTML = `<td style="color:${boatColour(k, n)}">■ ${sysid}</td><td class="mode"></td><td class="armed"></td>` +
      `<td class="link"></td><td class="battery"></td><td class="alpha"></td><td class="release"></td>`;
    if (steer) {
      const input = document.createElement("input");
      input.type = "number"; input.min = "0"; input.step = "0.01"; input.title = `α of boat ${sysid}, 1/s (Enter to set)`;
      input.addEventListener("change", () => control({ action: "alpha", sysid, value: +input.value }));
      tr.querySelector(".alpha").append(input);
      const button = document.createElement("button");
      button.addEventListener("click", () => control({ action: button.dataset.action, sysid }));
      tr.querySelector(".release").append(button);
    }
    body.append(tr);
  });
  S.boatTableFor = `${S.mode}:${sysids.join(",")}`;
}

function updatePanel(c) {
  const sysKey = `${S.mode}:${c.boats.map((b) => b.sysid).join(",")}`;
  if (S.boatTableFor !== sysKey) buildBoatTable();
  const op = c.operator;
  setText("clock", `t = ${c.t.toFixed(1)} s  ·  ${c.iSample + 1} samples`);
  setText("operator", (op.paused ? "TRACKING PAUSED · " : "") + `formation scale ${(op.overrides.scale || 1).toFixed(3)}` +
          (S.radiusM ? ` (radius ${(S.radiusM * (op.overrides.scale || 1)).toFixed(1)} m)` : "") +
          (op.released.length ? ` · released: ${op.released.join(", ")}` : ""));
  for (const b of c.boats) {
    const tr = document.querySelector(`#boats tr[data-sysid="${b.sysid}"]`);
    if (!tr) continue;
    tr.className = (b.link === "lost" ? "lost" : "") + (b.released ? " released" : "");
    tr.querySelector(".mode").textContent = b.mode;
    tr.querySelector(".armed").textContent = b.armed === null ? "–" : b.armed ? "armed" : "disarmed";
    tr.querySelector(".link").textContent = b.link;
    tr.querySelector(".battery").textContent = b.batteryPct === null || b.batteryPct === undefined ? "–" : `${b.batteryPct.toFixed(1)} %`;
    const input = tr.querySelector(".alpha input");
    if (input) { if (document.activeElement !== input && b.alpha !== null) input.value = b.alpha; }
    else tr.querySelector(".alpha").textContent = b.alpha === null ? "–" : b.alpha;
    const button = tr.querySelector(".release button");
    if (button) { button.dataset.action = b.released ? "take" : "release"; button.textContent = b.released ? "take back" : "release"; }
  }
  const est = c.sample && c.sample.estimate;
  if (est && est.valid && est.position) {
    const P = est.covariance;
    setText("estimate", `target estimate (${est.position[0].toFixed(1)}, ${est.position[1].toFixed(1)}) m, ` +
            `√tr P ${P ? Math.sqrt(P[0][0] + P[1][1]).toFixed(2) : "–"} m, √tr CRLB ${est.crlb_m === null ? "–" : est.crlb_m.toFixed(2)} m` +
            (est.stage ? ` (${est.stage})` : ""));
  } else setText("estimate", "target: no estimate yet");
  const rows = edgeRows(c);
  const body = document.querySelector("#edges tbody");
  const shown = rows.length <= MAX_EDGE_SERIES ? rows : [];
  if (body.children.length !== shown.length + (rows.length > MAX_EDGE_SERIES ? 1 : 0)) {
    body.innerHTML = shown.map((e) => `<tr data-edge="${e.a}-${e.b}"><td>${e.a}–${e.b}</td><td class="measured"></td><td class="desired"></td></tr>`).join("")
      + (rows.length > MAX_EDGE_SERIES ? `<tr data-edge="all"><td>${rows.length} edges: max error</td><td class="measured"></td><td class="desired"></td></tr>` : "");
  }
  shown.forEach((e, m) => {
    const tr = body.children[m];
    tr.querySelector(".measured").textContent = e.measured === null ? "–" : e.measured.toFixed(1);
    tr.querySelector(".desired").textContent = e.desired.toFixed(1);
    tr.querySelector(".measured").style.color = e.measured === null ? "" : errorColour(e.error, e.desired);
  });
  if (rows.length > MAX_EDGE_SERIES) {
    const worst = Math.max(...rows.map((e) => e.error || 0));
    body.lastChild.querySelector(".measured").textContent = worst.toFixed(1);
  }
  updateTags(c);
  updatePhase(c);
  updateEvents(c);
}

function eventList(t) {
  const out = S.events.filter((e) => e.t_s <= t).map((e) => ({ t: e.t_s, text: e.text, kind: e.kind }))
    .concat(phaseEvents(t));
  let previous = "";
  for (const r of S.samples) {  // the tracker's own events, once while they repeat
    if (r.t_s > t) break;
    const key = r.events.join("|");
    if (key && key !== previous) for (const text of r.events) {
      if (!isPhaseText(r, text)) out.push({ t: r.t_s, text, kind: "tracker" });  // phaseEvents says it
    }
    previous = key;
  }
  return out.sort((a, b) => a.t - b.t).slice(-MAX_EVENTS_SHOWN);
}

function updateEvents(c) {
  const key = `${S.events.length}:${c.iSample}`;
  if (key === S.shownEvents) return;
  S.shownEvents = key;
  const list = document.getElementById("events");
  list.innerHTML = eventList(c.t).reverse().map((e) =>
    `<li class="${e.kind || ""}">t=${e.t.toFixed(0)} s: ${e.text.replace(/[&<>]/g, (ch) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;" }[ch]))}</li>`).join("");
}

// --- controls ---------------------------------------------------------------------------------------------
async function control(body) {
  const ack = document.getElementById("ack");
  ack.className = ""; ack.textContent = `${body.action}…`;
  try {
    const answer = await fetch("/api/control", { method: "POST", body: JSON.stringify(body),
      headers: { "Content-Type": "application/json", Authorization: `token ${TOKEN}` } });
    const reply = await answer.json();
    if (answer.ok) ack.textContent = `✓ ${reply.ack}`;
    else { ack.className = "error"; ack.textContent = `✗ ${answer.status}: ${reply.error}`; }
  } catch (err) {
    ack.className = "error"; ack.textContent = `✗ ${err}`;
  }
}

document.getElementById("pause").addEventListener("click", () => control({ action: "pause" }));
document.getElementById("resume").addEventListener("click", () => control({ action: "resume" }));
document.getElementById("set-radius").addEventListener("click", () => {
  const v = +document.getElementById("radius").value;
  control({ action: "scale", value: S.radiusM ? v / S.radiusM : v });
});

// --- pointer, pan, zoom, playback -------------------------------------------------------------------------
let drag = null;
mapCanvas.addEventListener("mousemove", (ev) => {
  const [e, n] = toWorld(ev.offsetX, ev.offsetY);
  const geo = enuToGeodetic(e, n);
  setText("pointer", `E ${e.toFixed(1)} m  N ${n.toFixed(1)} m` + (geo ? `  ·  ${geo[0].toFixed(6)}°, ${geo[1].toFixed(6)}°` : ""));
  if (drag) {
    S.view.cx = drag.cx - (ev.clientX - drag.x) / S.view.k; S.view.cy = drag.cy + (ev.clientY - drag.y) / S.view.k;
    S.dirty = true;
  }
});
mapCanvas.addEventListener("mousedown", (ev) => { S.view.auto = false; drag = { x: ev.clientX, y: ev.clientY, cx: S.view.cx, cy: S.view.cy }; });
window.addEventListener("mouseup", () => { drag = null; });
mapCanvas.addEventListener("wheel", (ev) => {
  ev.preventDefault();
  S.view.auto = false;
  const before = toWorld(ev.offsetX, ev.offsetY);
  S.view.k *= Math.exp(-ev.deltaY * 0.0015);
  const after = toWorld(ev.offsetX, ev.offsetY);
  S.view.cx += before[0] - after[0]; S.view.cy += before[1] - after[1];
  S.dirty = true;
}, { passive: false });
document.getElementById("fit").addEventListener("click", () => { S.view.auto = true; S.dirty = true; });
const slider = document.getElementById("slider");
slider.addEventListener("input", () => { S.cursor = +slider.value; S.dirty = true; });
document.getElementById("play").addEventListener("click", () => {
  S.playing = !S.playing;
  if (S.playing && S.cursor >= +slider.max) S.cursor = +slider.min;
  document.getElementById("play").textContent = S.playing ? "pause" : "play";
});
document.getElementById("speed").addEventListener("change", (ev) => { S.speed = +ev.target.value; });
window.addEventListener("resize", () => { S.dirty = true; });

let lastFrame = performance.now();
function frame(now) {
  const dt = (now - lastFrame) / 1000;
  lastFrame = now;
  if (S.playing) {
    S.cursor = Math.min(+slider.max, S.cursor + dt * S.speed);
    slider.value = S.cursor;
    if (S.cursor >= +slider.max) { S.playing = false; document.getElementById("play").textContent = "play"; }
    S.dirty = true;
  }
  if (S.dirty && S.mode) {
    S.dirty = false;
    const started = performance.now();
    const c = current();
    drawMap(c);
    if (now - S.lastTableDraw > 200 || S.mode === "recording") {  // panel and plots at 5 Hz at most
      S.lastTableDraw = now;
      drawPlots(c);
      updatePanel(c);
    } else S.dirty = true;  // the panel is due in a few frames
    S.frameMs.push(performance.now() - started);
    if (S.frameMs.length > 2000) S.frameMs.shift();
  }
  requestAnimationFrame(frame);
}
connect();
requestAnimationFrame(frame);
