// rover-iba fleet map: plain JavaScript on a canvas, no libraries (docs/fleet-map.md).
//
// Everything the broker says reaches this page through the server's WebSocket, already checked
// there (rover_iba/web/sanitize.py); still, every string is shown with textContent or drawn with
// fillText, never parsed as HTML, so a rover id or a reason can only ever be text.
"use strict";

(() => {
  if (document.body.classList.contains("login")) {
    if (new URLSearchParams(location.search).has("failed")) document.getElementById("failed").hidden = false;
    return;
  }

  // --- constants -----------------------------------------------------------------------------
  const STATUS_COLOURS = {
    to_goal: "#2e9e44", follow_left: "#e07b00", follow_right: "#8e44ad", leaving: "#17a2b8",
    stopped: "#c0392b", failsafe: "#e6007a", pilot: "#b8860b", starting: "#5d6d7e", idle: "#7f8c8d",
    offline: "#34383b", unknown: "#aab7b8", other: "#1f618d",
  };
  // each rover's own colour (outline, trail, goal): dark enough on the light map, none of them the scans' red
  const ROVER_COLOURS = ["#1f77b4", "#00897b", "#8c564b", "#6a3d9a", "#c2185b", "#827717", "#283593", "#ef6c00",
    "#455a64", "#2e7d32"];
  const STALE_MS = 3000;          // no state for this long: drawn as stale
  const SCAN_KEEP_MS = 3000;      // a scan older than this is no longer drawn
  const LATLON_TO_M = 0.011131884502145034;   // ArduPilot Location.h: metres per 1e-7 degree
  const TILE = 256;
  const EVENTS_SHOWN = 40;
  const SAMPLES_KEPT = 20000;

  // --- state ---------------------------------------------------------------------------------
  const rovers = new Map();       // id -> {id, on, s, sc, st, evs, tr, rx, seenMs, scanMs, colour}
  let hello = null;
  let selected = null;
  let view = "local";
  let goalArmed = false;
  let nextReq = 1;
  const requests = new Map();     // req -> {li, text}
  let cam = { n: 0, e: 0, scale: 12 };            // local: metres at the centre, pixels per metre
  let camLL = { lat: 0, lon: 0, zoom: 18 };       // lat/lon: centre and Web Mercator zoom
  let userMoved = false;
  let dirty = true;
  let framePending = false;
  let serverOffsetS = 0;          // server unix time minus this page's, from the last batch
  const pendingSamples = [];      // states applied since the last frame: for latency figures
  const tiles = new Map();
  let ws = null;
  let retryMs = 500;

  const canvas = document.getElementById("map");
  const ctx = canvas.getContext("2d");
  const $ = (id) => document.getElementById(id);

  // What the tests and the benchmark read: what was drawn, where, and when.
  const exposed = {
    samples: [], drawn: {}, frames: 0, messages: 0, errors: 0, replies: [],
    rovers: () => Array.from(rovers.values()).map((r) => ({ id: r.id, on: r.on, s: r.s, st: r.st,
      scan: r.sc ? r.sc.points : [], events: r.evs.map((e) => e.event) })),
    project: (n, e) => toScreen(n, e, null),
    view: () => view,
    camera: () => (view === "local" ? { ...cam } : { ...camLL }),
  };
  window.fleetMap = exposed;

  function el(tag, cls, text) {
    const node = document.createElement(tag);
    if (cls) node.className = cls;
    if (text !== undefined) node.textContent = String(text);
    return node;
  }
  const finite = (v) => typeof v === "number" && Number.isFinite(v);
  const fmt = (v, d) => (finite(v) ? v.toFixed(d) : "–");
  const colourOf = (id) => {
    let h = 0;
    for (const ch of id) h = (h * 31 + ch.codePointAt(0)) >>> 0;
    return ROVER_COLOURS[h % ROVER_COLOURS.length];
  };

  // --- geometry ------------------------------------------------------------------------------
  // Local NED (north, east) metres to lat/lon from a reference point known in both, the flat-earth
  // way ArduPilot's Location class does it (rover_iba/mavlink/geodesy.py).
  function llFrom(ref, n, e) {
    const lat = ref.lat + ((n - ref.n) / LATLON_TO_M) * 1e-7;
    const scale = Math.max(Math.cos(((ref.lat + lat) / 2) * Math.PI / 180), 0.01);
    return [lat, ref.lon + ((e - ref.e) / LATLON_TO_M / scale) * 1e-7];
  }
  // Web Mercator: world pixels at zoom z (OpenStreetMap slippy-map tiles).
  function mercator(lat, lon, z) {
    const size = TILE * 2 ** z;
    const phi = Math.max(Math.min(lat, 85.0511), -85.0511) * Math.PI / 180;
    return [((lon + 180) / 360) * size, (1 - Math.log(Math.tan(phi) + 1 / Math.cos(phi)) / Math.PI) / 2 * size];
  }
  function unmercator(x, y, z) {
    const size = TILE * 2 ** z;
    const lon = (x / size) * 360 - 180;
    const lat = Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / size))) * 180 / Math.PI;
    return [lat, lon];
  }
  function cssSize() {
    return [canvas.clientWidth, canvas.clientHeight];
  }
  // A point to screen pixels: local metres, or in the lat/lon view through ``ref`` (a point known
  // both ways: the rover's own state, or the world's home) or directly from [lat, lon].
  function toScreen(n, e, ref) {
    const [w, h] = cssSize();
    if (view === "local") return [w / 2 + (e - cam.e) * cam.scale, h / 2 - (n - cam.n) * cam.scale];
    if (!ref) return null;
    const [lat, lon] = llFrom(ref, n, e);
    return llToScreen(lat, lon);
  }
  function llToScreen(lat, lon) {
    const [w, h] = cssSize();
    const [cx, cy] = mercator(camLL.lat, camLL.lon, camLL.zoom);
    const [x, y] = mercator(lat, lon, camLL.zoom);
    return [w / 2 + x - cx, h / 2 + y - cy];
  }
  function fromScreen(sx, sy) {
    const [w, h] = cssSize();
    if (view === "local") return { n: cam.n - (sy - h / 2) / cam.scale, e: cam.e + (sx - w / 2) / cam.scale };
    const [cx, cy] = mercator(camLL.lat, camLL.lon, camLL.zoom);
    const [lat, lon] = unmercator(cx + sx - w / 2, cy + sy - h / 2, camLL.zoom);
    return { lat, lon };
  }
  function refOf(r) {
    const s = r.s;
    if (!s || !finite(s.lat_deg) || !finite(s.lon_deg) || !finite(s.x_m) || !finite(s.y_m)) return null;
    return { lat: s.lat_deg, lon: s.lon_deg, n: s.x_m, e: s.y_m };
  }
  function roverScreen(r) {
    const s = r.s;
    if (!s) return null;
    if (view === "local") return finite(s.x_m) && finite(s.y_m) ? toScreen(s.x_m, s.y_m, null) : null;
    return finite(s.lat_deg) && finite(s.lon_deg) ? llToScreen(s.lat_deg, s.lon_deg) : null;
  }
  function worldRef() {
    const w = hello && hello.world;
    return w ? { lat: w.home.lat_deg, lon: w.home.lon_deg, n: 0, e: 0 } : null;
  }

  // --- drawing -------------------------------------------------------------------------------
  function requestDraw() {
    dirty = true;
    if (!framePending) {
      framePending = true;
      requestAnimationFrame(frame);
    }
  }
  function frame() {
    framePending = false;
    if (!dirty) return;
    dirty = false;
    try {
      draw();
    } catch (err) {
      exposed.errors += 1;
      console.error("fleet map: drawing failed", err);
    }
    const drawnMs = performance.timeOrigin + performance.now();
    exposed.frames += 1;
    for (const p of pendingSamples) {
      exposed.samples.push({ id: p.id, t_s: p.t_s, rx: p.rx, drawn_ms: drawnMs });
    }
    if (exposed.samples.length > SAMPLES_KEPT) exposed.samples.splice(0, exposed.samples.length - SAMPLES_KEPT);
    pendingSamples.length = 0;
  }
  // The backing store follows the canvas's laid-out size, checked at every frame: the layout can
  // change it without a window resize (the panel, the page zoom), and setting it clears the canvas.
  function matchBacking() {
    const dpr = window.devicePixelRatio || 1;
    const [w, h] = cssSize();
    const bw = Math.max(1, Math.round(w * dpr)), bh = Math.max(1, Math.round(h * dpr));
    if (canvas.width !== bw || canvas.height !== bh) {
      canvas.width = bw;
      canvas.height = bh;
    }
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  }

  function draw() {
    matchBacking();
    const [w, h] = cssSize();
    ctx.clearRect(0, 0, w, h);
    ctx.fillStyle = "#fbfbf8";
    ctx.fillRect(0, 0, w, h);
    if (view === "latlon") drawTiles(w, h);
    else drawGrid(w, h);
    drawWorld();
    const now = Date.now();
    const drawn = {};
    const order = Array.from(rovers.values()).sort((a, b) => (a.id === selected) - (b.id === selected));
    for (const r of order) drawRoverUnder(r, now);
    for (const r of order) {
      const at = drawRover(r, now);
      if (at) drawn[r.id] = at;
    }
    exposed.drawn = drawn;
    drawScale(w, h);
  }

  function niceStep(metresPerPx, targetPx) {
    const raw = metresPerPx * targetPx;
    const p = 10 ** Math.floor(Math.log10(raw));
    for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
    return 10 * p;
  }
  function drawGrid(w, h) {
    const step = niceStep(1 / cam.scale, 80);
    const tl = fromScreen(0, 0);
    const br = fromScreen(w, h);
    ctx.lineWidth = 1;
    ctx.strokeStyle = "#e6e8e6";
    ctx.beginPath();
    for (let e = Math.ceil(tl.e / step) * step; e <= br.e; e += step) {
      const [x] = toScreen(0, e, null);
      ctx.moveTo(Math.round(x) + 0.5, 0);
      ctx.lineTo(Math.round(x) + 0.5, h);
    }
    for (let n = Math.ceil(br.n / step) * step; n <= tl.n; n += step) {
      const [, y] = toScreen(n, 0, null);
      ctx.moveTo(0, Math.round(y) + 0.5);
      ctx.lineTo(w, Math.round(y) + 0.5);
    }
    ctx.stroke();
    const [ox, oy] = toScreen(0, 0, null);
    ctx.strokeStyle = "#c8ccc8";
    ctx.beginPath();
    ctx.moveTo(ox - 8, oy); ctx.lineTo(ox + 8, oy); ctx.moveTo(ox, oy - 8); ctx.lineTo(ox, oy + 8);
    ctx.stroke();
    ctx.fillStyle = "#98a09a";
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillText("N ↑  origin", ox + 4, oy - 4);
  }
  function drawTiles(w, h) {
    const layer = hello && hello.tiles;
    if (!layer) return;
    const z = Math.max(0, Math.min(layer.max_zoom, Math.round(camLL.zoom)));
    const k = 2 ** (camLL.zoom - z);      // screen pixels per tile pixel at this zoom
    const [cx, cy] = mercator(camLL.lat, camLL.lon, z);
    const x0 = cx - w / 2 / k;
    const y0 = cy - h / 2 / k;
    const n = 2 ** z;
    for (let tx = Math.floor(x0 / TILE); tx <= Math.floor((x0 + w / k) / TILE); tx++) {
      for (let ty = Math.floor(y0 / TILE); ty <= Math.floor((y0 + h / k) / TILE); ty++) {
        if (ty < 0 || ty >= n) continue;
        const wrapped = ((tx % n) + n) % n;
        const img = tile(layer.url, z, wrapped, ty);
        if (img.complete && img.naturalWidth > 0) {
          ctx.drawImage(img, (tx * TILE - x0) * k, (ty * TILE - y0) * k, TILE * k + 0.5, TILE * k + 0.5);
        }
      }
    }
  }
  function tile(template, z, x, y) {
    const url = template.replace("{z}", String(z)).replace("{x}", String(x)).replace("{y}", String(y));
    let img = tiles.get(url);
    if (!img) {
      img = new Image();
      img.referrerPolicy = "no-referrer";
      img.onload = requestDraw;
      img.src = url;
      tiles.set(url, img);
      if (tiles.size > 400) tiles.delete(tiles.keys().next().value);
    }
    return img;
  }
  function path(points, ref) {
    ctx.beginPath();
    let first = true;
    for (const [n, e] of points) {
      const p = toScreen(n, e, ref);
      if (!p) return false;
      if (first) ctx.moveTo(p[0], p[1]); else ctx.lineTo(p[0], p[1]);
      first = false;
    }
    return !first;
  }
  function drawWorld() {
    const world = hello && hello.world;
    if (!world) return;
    const ref = worldRef();
    if (world.boundary && path(world.boundary, ref)) {
      ctx.closePath();
      ctx.strokeStyle = "#7b7d7d";
      ctx.lineWidth = 2;
      ctx.stroke();
    }
    ctx.fillStyle = "#b8bcbf";
    ctx.strokeStyle = "#7b7d7d";
    ctx.lineWidth = 1;
    for (const poly of world.polygons) {
      if (path(poly, ref)) { ctx.closePath(); ctx.fill(); ctx.stroke(); }
    }
    for (const [n, e, radius] of world.circles) {
      const c = toScreen(n, e, ref);
      const edge = toScreen(n + radius, e, ref);
      if (!c || !edge) continue;
      ctx.beginPath();
      ctx.arc(c[0], c[1], Math.hypot(edge[0] - c[0], edge[1] - c[1]), 0, 2 * Math.PI);
      ctx.fill();
      ctx.stroke();
    }
    ctx.fillStyle = "#7b7d7d";
    ctx.font = "11px system-ui, sans-serif";
    const corner = world.boundary ? toScreen(world.boundary[0][0], world.boundary[0][1], ref) : null;
    if (corner) ctx.fillText(`world: ${world.name}`, corner[0] + 4, corner[1] - 4);
  }
  function stale(r, now) {
    return r.on === false || !r.seenMs || now - r.seenMs > STALE_MS;
  }
  // Trail, goal line, scan: under every rover's glyph.
  function drawRoverUnder(r, now) {
    const s = r.s;
    const ref = refOf(r);
    const trail = r.tr.filter((p) => finite(p[1]) && finite(p[2]));
    if (trail.length > 1) {
      ctx.beginPath();
      let first = true;
      for (const p of trail) {
        const at = view === "local" ? toScreen(p[1], p[2], null)
          : finite(p[3]) && finite(p[4]) ? llToScreen(p[3], p[4]) : null;
        if (!at) continue;
        if (first) ctx.moveTo(at[0], at[1]); else ctx.lineTo(at[0], at[1]);
        first = false;
      }
      ctx.strokeStyle = r.colour;
      ctx.globalAlpha = 0.55;
      ctx.lineWidth = 2;
      ctx.stroke();
      ctx.globalAlpha = 1;
    }
    const me = roverScreen(r);
    if (s && s.goal) {
      const g = toScreen(s.goal.x_m, s.goal.y_m, ref);
      if (g) {
        if (me) {
          ctx.setLineDash([6, 5]);
          ctx.strokeStyle = r.colour;
          ctx.lineWidth = 1.5;
          ctx.beginPath(); ctx.moveTo(me[0], me[1]); ctx.lineTo(g[0], g[1]); ctx.stroke();
          ctx.setLineDash([]);
        }
        ctx.strokeStyle = r.colour;
        ctx.lineWidth = 2.5;
        ctx.beginPath();
        ctx.moveTo(g[0] - 7, g[1] - 7); ctx.lineTo(g[0] + 7, g[1] + 7);
        ctx.moveTo(g[0] + 7, g[1] - 7); ctx.lineTo(g[0] - 7, g[1] + 7);
        ctx.stroke();
        ctx.fillStyle = r.colour;
        ctx.font = "11px system-ui, sans-serif";
        ctx.fillText(s.goal.id || "goal", g[0] + 9, g[1] + 4);
      }
    }
    const sc = r.sc;
    if (sc && now - r.scanMs <= SCAN_KEEP_MS && sc.points.length) {
      // placed with the scan's own pose, through this rover's reference in the lat/lon view
      ctx.fillStyle = "#d10f2f";
      for (const [n, e] of sc.points) {
        const p = toScreen(n, e, ref);
        if (p) ctx.fillRect(p[0] - 2, p[1] - 2, 4, 4);
      }
      if (finite(sc.max_range_m) && me && view === "local") {
        ctx.strokeStyle = "rgba(209, 15, 47, 0.12)";
        ctx.lineWidth = 1;
        ctx.beginPath();
        ctx.arc(me[0], me[1], sc.max_range_m * cam.scale, 0, 2 * Math.PI);
        ctx.stroke();
      }
    }
  }
  function drawRover(r, now) {
    const s = r.s;
    const at = roverScreen(r);
    if (!s || !at) return null;
    const [x, y] = at;
    const kind = r.st[0];
    const colour = STATUS_COLOURS[kind] || STATUS_COLOURS.other;
    const old = stale(r, now);
    const hd = (finite(s.heading_deg) ? s.heading_deg : 0) * Math.PI / 180;
    ctx.save();
    ctx.translate(x, y);
    ctx.rotate(hd);                 // heading clockwise from north = screen clockwise from up
    if (r.id === selected) {
      ctx.strokeStyle = "#2e86c1";
      ctx.lineWidth = 3;
      ctx.beginPath(); ctx.arc(0, 0, 17, 0, 2 * Math.PI); ctx.stroke();
    }
    ctx.beginPath();
    ctx.moveTo(0, -13); ctx.lineTo(9, 9); ctx.lineTo(0, 4); ctx.lineTo(-9, 9); ctx.closePath();
    ctx.fillStyle = old ? "#ffffff" : colour;
    ctx.fill();
    ctx.lineWidth = 2;
    ctx.strokeStyle = old ? colour : r.colour;
    ctx.stroke();
    ctx.restore();
    ctx.font = "600 12px system-ui, sans-serif";
    ctx.fillStyle = "#1d2327";
    ctx.fillText(r.id, x + 14, y - 4);
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = colour;
    const label = old ? `${r.st[1]} (no state for ${((now - (r.seenMs || now)) / 1000).toFixed(0)} s)` : r.st[1];
    ctx.fillText(label.length > 40 ? `${label.slice(0, 39)}…` : label, x + 14, y + 10);   // the card has it whole
    return { x_m: s.x_m, y_m: s.y_m, t_s: s.t_s, sx: x, sy: y, kind, colour: old ? "#ffffff" : colour };
  }
  function drawScale(w, h) {
    let mPerPx;
    if (view === "local") mPerPx = 1 / cam.scale;
    else {
      const c = fromScreen(w / 2, h / 2);
      mPerPx = (156543.03392 * Math.cos(c.lat * Math.PI / 180)) / 2 ** camLL.zoom;
    }
    const m = niceStep(mPerPx, 100);
    const px = m / mPerPx;
    ctx.strokeStyle = "#1d2327";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(12, h - 14); ctx.lineTo(12 + px, h - 14);
    ctx.moveTo(12, h - 19); ctx.lineTo(12, h - 9); ctx.moveTo(12 + px, h - 19); ctx.lineTo(12 + px, h - 9);
    ctx.stroke();
    ctx.fillStyle = "#1d2327";
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillText(m >= 1000 ? `${m / 1000} km` : `${m} m`, 16 + px, h - 10);
  }

  // --- the panel -----------------------------------------------------------------------------
  function card(r) {
    if (r.card) return r.card;
    const c = el("div", "card");
    c.dataset.rover = r.id;
    const top = el("div");
    r.nameEl = top.appendChild(el("span", "name", r.id));
    top.appendChild(document.createTextNode(" "));
    r.statusEl = top.appendChild(el("span", "status"));
    c.appendChild(top);
    const grid = el("div", "grid");
    r.fields = {};
    for (const [key, label] of [["pos", "N, E"], ["heading", "heading"], ["speed", "speed"], ["near", "nearest"],
      ["mode", "mode"], ["link", "link"], ["goal", "goal"], ["event", "last event"]]) {
      grid.appendChild(el("span", "", label));
      r.fields[key] = grid.appendChild(el("span", `f-${key}`));
    }
    c.appendChild(grid);
    c.addEventListener("click", () => select(r.id));
    r.card = c;
    const list = $("rovers");
    const after = Array.from(list.children).find((n) => n.dataset.rover > r.id);
    list.insertBefore(c, after || null);
    $("count").textContent = `(${rovers.size})`;
    return c;
  }
  function renderCard(r, now) {
    const c = card(r);
    const s = r.s || {};
    const colour = STATUS_COLOURS[r.st[0]] || STATUS_COLOURS.other;
    c.style.borderLeftColor = colour;
    c.classList.toggle("selected", r.id === selected);
    c.classList.toggle("stale", stale(r, now));
    r.statusEl.textContent = r.st[1];
    r.statusEl.style.color = colour;
    const f = r.fields;
    f.pos.textContent = `${fmt(s.x_m, 1)}, ${fmt(s.y_m, 1)} m`;
    f.heading.textContent = `${fmt(s.heading_deg, 0)}°`;
    f.speed.textContent = `${fmt(s.speed_mps, 2)} m/s`;
    f.near.textContent = finite(s.nearest_obstacle_m) ? `${s.nearest_obstacle_m.toFixed(2)} m` : "nothing in range";
    f.mode.textContent = `${s.mode || "?"}${s.armed ? ", armed" : s.armed === false ? ", disarmed" : ""} · ` +
      `${s.planner || "?"} ${s.planner_mode || "?"}`;
    const age = r.seenMs ? ((now - r.seenMs) / 1000).toFixed(1) : "–";
    f.link.textContent = `${r.on === false ? "OFFLINE" : r.on ? "online" : "online ?"} · autopilot ` +
      `${s.link_ok ? "ok" : s.link_ok === false ? "LOST" : "?"} · state ${age} s ago`;
    f.goal.textContent = s.goal ? `${s.goal.id || "?"} (${fmt(s.goal.x_m, 1)}, ${fmt(s.goal.y_m, 1)})` : "none";
    const ev = r.evs[r.evs.length - 1];
    f.event.textContent = ev ? eventText(ev) : "–";
  }
  function eventText(ev) {
    const bits = [ev.event];
    if (ev.goal_id) bits.push(ev.goal_id);
    if (ev.side) bits.push(ev.side);
    if (ev.mode) bits.push(`(${ev.mode})`);
    if (finite(ev.nearest_m)) bits.push(`at ${ev.nearest_m.toFixed(2)} m`);
    return bits.join(" ") + (ev.reason ? `: ${ev.reason}` : "");
  }
  function clock(unixS) {
    return finite(unixS) ? new Date((unixS - serverOffsetS) * 1000).toLocaleTimeString() : "";
  }
  function logEvent(id, ev) {
    const list = $("events");
    list.insertBefore(el("li", `ev-${ev.event}`, `${clock(ev.rx)} ${id} ${eventText(ev)}`), list.firstChild);
    while (list.children.length > EVENTS_SHOWN) list.removeChild(list.lastChild);
  }
  function select(id) {
    selected = rovers.has(id) ? id : null;
    $("selected-name").textContent = selected ? selected : "(select a rover)";
    const can = Boolean(hello && hello.control && selected);
    for (const b of ["goal-arm", "cmd-stop", "cmd-resume", "cmd-hold"]) $(b).disabled = !can;
    if (!can) arm(false);
    for (const r of rovers.values()) if (r.card) r.card.classList.toggle("selected", r.id === selected);
    requestDraw();
  }
  function arm(on) {
    goalArmed = on && Boolean(hello && hello.control && selected);
    $("goal-arm").classList.toggle("armed", goalArmed);
    canvas.classList.toggle("armed", goalArmed);
    const hint = $("hint");
    hint.hidden = !goalArmed;
    hint.textContent = goalArmed ? `click where ${selected} should go (Esc: cancel)` : "";
  }

  // --- requests --------------------------------------------------------------------------------
  function send(doc, text) {
    if (!ws || ws.readyState !== WebSocket.OPEN || !hello || !hello.control) return;
    const req = nextReq++;
    const li = el("li", "sent", `${text}: sending…`);
    const list = $("requests");
    list.insertBefore(li, list.firstChild);
    while (list.children.length > 30) list.removeChild(list.lastChild);
    requests.set(req, { li, text });
    ws.send(JSON.stringify({ ...doc, req }));
  }
  function onReply(m) {
    exposed.replies.push({ req: m.req, state: m.state, reason: m.reason, rover: m.rover, id: m.id });
    const r = requests.get(m.req);
    const words = { sent: "sent, waiting for the ack", accepted: "accepted", refused: "refused",
      timeout: "no ack", error: "not sent" };
    const text = `${r ? r.text : "request"}${m.id ? ` [${m.id}]` : ""}: ${words[m.state] || m.state}` +
      (m.reason ? ` — ${m.reason}` : "");
    if (r) {
      r.li.textContent = text;
      r.li.className = m.state;
    } else {
      const list = $("requests");
      list.insertBefore(el("li", m.state, text), list.firstChild);
    }
  }
  function sendGoalAt(sx, sy) {
    const p = fromScreen(sx, sy);
    if (view === "local") {
      const n = Math.round(p.n * 100) / 100;
      const e = Math.round(p.e * 100) / 100;
      send({ type: "goal", rover: selected, x_m: n, y_m: e }, `goal N ${n.toFixed(2)} E ${e.toFixed(2)} → ${selected}`);
    } else {
      const lat = Math.round(p.lat * 1e7) / 1e7;
      const lon = Math.round(p.lon * 1e7) / 1e7;
      send({ type: "goal", rover: selected, lat_deg: lat, lon_deg: lon },
        `goal ${lat.toFixed(7)}, ${lon.toFixed(7)} → ${selected}`);
    }
  }
  for (const command of ["stop", "resume", "hold"]) {
    $(`cmd-${command}`).addEventListener("click", () => {
      if (selected) send({ type: "command", rover: selected, command }, `${command} → ${selected}`);
    });
  }
  $("goal-arm").addEventListener("click", () => arm(!goalArmed));
  document.addEventListener("keydown", (ev) => { if (ev.key === "Escape") arm(false); });

  // --- the feed --------------------------------------------------------------------------------
  function rover(id) {
    let r = rovers.get(id);
    if (!r) {
      r = { id, on: null, s: null, sc: null, st: ["unknown", "no state yet"], evs: [], tr: [], rx: null,
        seenMs: 0, scanMs: 0, colour: colourOf(id) };
      rovers.set(id, r);
    }
    return r;
  }
  function applyHello(m) {
    hello = m;
    for (const r of rovers.values()) if (r.card) r.card.remove();
    rovers.clear();
    const now = Date.now();
    serverOffsetS = m.now - now / 1000;
    for (const v of m.fleet) {
      const r = rover(v.id);
      Object.assign(r, { on: v.on, s: v.s, sc: v.sc, st: v.st, evs: v.evs, tr: v.tr, rx: v.rx });
      r.seenMs = v.rx ? (v.rx - serverOffsetS) * 1000 : 0;
      r.scanMs = r.seenMs;
      renderCard(r, now);
    }
    const events = m.fleet.flatMap((v) => v.evs.map((ev) => [v.id, ev])).sort((a, b) => a[1].rx - b[1].rx);
    $("events").textContent = "";
    for (const [id, ev] of events.slice(-EVENTS_SHOWN)) logEvent(id, ev);
    $("user").textContent = m.user ? `operator: ${m.user}` : "";
    $("logout").hidden = !m.user;
    $("control").hidden = !m.control;
    const note = $("view-only");
    note.hidden = m.control;
    note.textContent = m.control ? "" : m.login ? "View only: this server does not take goals or commands."
      : "View only: no login on this server, so no goals or commands (start it with --passwd to steer).";
    $("attribution").textContent = m.tiles && m.tiles.attribution ? m.tiles.attribution : "";
    setBroker(m.broker.connected, m.broker.address);
    setDrops(m.drops);
    if (selected && !rovers.has(selected)) selected = null;
    select(selected);
    if (!userMoved) fit();
    requestDraw();
  }
  function setBroker(connected, address) {
    const b = $("broker");
    if (address) b.dataset.address = address;
    b.textContent = `broker ${connected ? "connected" : "DISCONNECTED"}`;
    b.title = b.dataset.address || "";
    b.className = connected ? "pill" : "pill bad";
  }
  function setDrops(counts) {
    const entries = Object.entries(counts || {});
    $("drops").textContent = entries.length
      ? `Dropped from the broker: ${entries.map(([k, n]) => `${k} ${n}`).join(", ")}` : "";
  }
  function applyBatch(m) {
    serverOffsetS = m.now - Date.now() / 1000;
    const now = Date.now();
    const touched = new Set();
    for (const it of m.items) {
      try {
        applyItem(it, now, touched);
      } catch (err) {
        exposed.errors += 1;
        console.error("fleet map: an item could not be shown", err);
      }
    }
    for (const id of touched) renderCard(rovers.get(id), now);
    if (!userMoved && touched.size && exposed.frames < 3) fit();
    requestDraw();
  }
  function applyItem(it, now, touched) {
    if (it.k === "broker") { setBroker(it.connected); return; }
    if (it.k === "drops") { setDrops(it.counts); return; }
    if (it.type === "reply") { onReply(it); return; }
    const r = rover(it.id);
    touched.add(r.id);
    if (it.st) r.st = it.st;
    if (it.k === "state") {
      r.s = it.s;
      r.seenMs = now;
      if (it.tr) {
        r.tr.push(it.tr);
        const oldest = it.rx - ((hello && hello.trail_s) || 300);
        while (r.tr.length && r.tr[0][0] < oldest) r.tr.shift();
      }
      pendingSamples.push({ id: r.id, t_s: it.s.t_s, rx: it.rx });
    } else if (it.k === "scan") {
      r.sc = it.sc;
      r.scanMs = now;
    } else if (it.k === "event") {
      r.evs.push(it.ev);
      if (r.evs.length > 20) r.evs.shift();
      logEvent(r.id, it.ev);
    } else if (it.k === "online") {
      r.on = it.on;
    }
  }
  function connect() {
    ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
    ws.onopen = () => {
      retryMs = 500;
      const l = $("link");
      l.textContent = "live";
      l.className = "pill";
    };
    ws.onmessage = (ev) => {
      exposed.messages += 1;
      let m;
      try {
        m = JSON.parse(ev.data);
      } catch (err) {
        exposed.errors += 1;
        return;
      }
      if (m.type === "hello") applyHello(m);
      else if (m.type === "batch") applyBatch(m);
      else if (m.type === "reply") { onReply(m); }
    };
    ws.onclose = () => {
      const l = $("link");
      l.textContent = "reconnecting…";
      l.className = "pill bad";
      if (hello && hello.login) {
        // a session that ended (logout elsewhere, server restart): back to the login page
        fetch("/", { redirect: "manual", cache: "no-store" }).then((r) => {
          if (r.type === "opaqueredirect") location.href = "/login";
        }).catch(() => {});
      }
      setTimeout(connect, retryMs);
      retryMs = Math.min(retryMs * 2, 10000);
    };
  }

  // --- moving the map --------------------------------------------------------------------------
  function fit() {
    const pts = [];
    for (const r of rovers.values()) {
      const s = r.s;
      if (!s) continue;
      if (view === "local") {
        if (finite(s.x_m) && finite(s.y_m)) pts.push([s.x_m, s.y_m]);
        if (s.goal) pts.push([s.goal.x_m, s.goal.y_m]);
      } else if (finite(s.lat_deg) && finite(s.lon_deg)) pts.push([s.lat_deg, s.lon_deg]);
    }
    const world = hello && hello.world;
    if (world && view === "local") for (const p of world.boundary || [world.start, world.goal]) pts.push(p);
    if (world && view === "latlon" && !pts.length) pts.push([world.home.lat_deg, world.home.lon_deg]);
    if (!pts.length) return;
    const [w, h] = cssSize();
    const lo = [Math.min(...pts.map((p) => p[0])), Math.min(...pts.map((p) => p[1]))];
    const hi = [Math.max(...pts.map((p) => p[0])), Math.max(...pts.map((p) => p[1]))];
    if (view === "local") {
      cam.n = (lo[0] + hi[0]) / 2;
      cam.e = (lo[1] + hi[1]) / 2;
      cam.scale = Math.min(60, Math.max(0.05, Math.min((w - 60) / Math.max(hi[1] - lo[1], 5),
        (h - 60) / Math.max(hi[0] - lo[0], 5))));
    } else {
      camLL.lat = (lo[0] + hi[0]) / 2;
      camLL.lon = (lo[1] + hi[1]) / 2;
      let z = 21;
      while (z > 1) {
        const a = mercator(hi[0], lo[1], z);
        const b = mercator(lo[0], hi[1], z);
        if (b[0] - a[0] < w - 60 && b[1] - a[1] < h - 60) break;
        z -= 0.5;
      }
      camLL.zoom = z;
    }
    requestDraw();
  }
  function setView(v) {
    if (v === view) return;
    const [w, h] = cssSize();
    const centre = fromScreen(w / 2, h / 2);
    const anyRef = Array.from(rovers.values()).map(refOf).find(Boolean) || worldRef();
    if (v === "latlon" && anyRef) {
      [camLL.lat, camLL.lon] = llFrom(anyRef, centre.n, centre.e);
      camLL.zoom = Math.log2(cam.scale * 156543.03392 * Math.cos(camLL.lat * Math.PI / 180));
    } else if (v === "local" && anyRef) {
      const dn = (centre.lat - anyRef.lat) * 1e7 * LATLON_TO_M;
      const de = (centre.lon - anyRef.lon) * 1e7 * LATLON_TO_M * Math.cos(anyRef.lat * Math.PI / 180);
      cam.n = anyRef.n + dn;
      cam.e = anyRef.e + de;
      cam.scale = 2 ** camLL.zoom / (156543.03392 * Math.cos(centre.lat * Math.PI / 180));
    }
    view = v;
    $("view-local").classList.toggle("on", v === "local");
    $("view-latlon").classList.toggle("on", v === "latlon");
    if (!anyRef) fit();
    requestDraw();
  }
  $("view-local").addEventListener("click", () => setView("local"));
  $("view-latlon").addEventListener("click", () => setView("latlon"));
  $("fit").addEventListener("click", () => { userMoved = false; fit(); });

  let drag = null;
  canvas.addEventListener("pointerdown", (ev) => {
    drag = { x: ev.offsetX, y: ev.offsetY, moved: false };
    canvas.setPointerCapture(ev.pointerId);
  });
  canvas.addEventListener("pointermove", (ev) => {
    if (!drag) return;
    const dx = ev.offsetX - drag.x;
    const dy = ev.offsetY - drag.y;
    if (!drag.moved && Math.hypot(dx, dy) < 4) return;
    drag.moved = true;
    userMoved = true;
    if (view === "local") {
      cam.e -= dx / cam.scale;
      cam.n += dy / cam.scale;
    } else {
      const [cx, cy] = mercator(camLL.lat, camLL.lon, camLL.zoom);
      [camLL.lat, camLL.lon] = unmercator(cx - dx, cy - dy, camLL.zoom);
    }
    drag.x = ev.offsetX;
    drag.y = ev.offsetY;
    requestDraw();
  });
  canvas.addEventListener("pointerup", (ev) => {
    const was = drag;
    drag = null;
    if (!was || was.moved) return;
    const hit = Array.from(rovers.values()).map((r) => [r, roverScreen(r)]).filter(([, p]) => p)
      .map(([r, p]) => [r, Math.hypot(p[0] - ev.offsetX, p[1] - ev.offsetY)]).sort((a, b) => a[1] - b[1])[0];
    if (goalArmed && selected) {
      sendGoalAt(ev.offsetX, ev.offsetY);
      arm(false);
    } else if (hit && hit[1] < 18) {
      select(hit[0].id);
    }
  });
  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    userMoved = true;
    const before = fromScreen(ev.offsetX, ev.offsetY);
    const k = Math.exp(-ev.deltaY / 500);
    if (view === "local") {
      cam.scale = Math.min(400, Math.max(0.01, cam.scale * k));
      const after = fromScreen(ev.offsetX, ev.offsetY);
      cam.n += before.n - after.n;
      cam.e += before.e - after.e;
    } else {
      camLL.zoom = Math.min(23, Math.max(1, camLL.zoom + Math.log2(k)));
      const after = fromScreen(ev.offsetX, ev.offsetY);
      camLL.lat += before.lat - after.lat;
      camLL.lon += before.lon - after.lon;
    }
    requestDraw();
  }, { passive: false });

  window.addEventListener("resize", requestDraw);
  if (window.ResizeObserver) new ResizeObserver(requestDraw).observe(canvas);
  // a browser may drop a canvas's pixels (the GPU process reset under load, a laptop waking):
  // draw again once it gives the context back
  canvas.addEventListener("contextrestored", requestDraw);
  setInterval(() => {          // ages and stale marks move on without new data
    const now = Date.now();
    for (const r of rovers.values()) renderCard(r, now);
    requestDraw();
  }, 1000);
  requestDraw();
  connect();
})();
