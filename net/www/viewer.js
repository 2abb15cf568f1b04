// The pnbridge live viewer: skeletons from the WebSocket at /ws (the wire
// format is in net/viewer.h), drawn on a 2D canvas with our own perspective
// projection (no WebGL: it works wherever a canvas does), an orbit camera,
// a floor grid, the panel from /status once a second, and a timeline of the
// last transitions coloured by trigger.  Each /status is also handed to
// the console (console.js) as a "pnbstatus" event; window.pnbPollMs, when
// the console sets it, is the polling period.
(function () {
  "use strict";

  const PALETTE = ["#ff8c1a", "#3db8ff", "#7bd94a", "#ff4f8b",
                   "#c08cff", "#ffd23f", "#4de0c8", "#ff6a3d"];
  const TRIGGER_COLOURS = {cue: "#4da3ff", detect: "#ffb000", schedule: "#b07aff",
                           return: "#3ddc84"};
  const SOURCES = ["live", "transition", "clip"];
  const STALE_MS = 3000;          // an avatar without frames this long is drawn faded
  const TIMELINE_S = 60;          // the timeline shows the last minute
  const MAX_TRANSITIONS = 20;
  const GRID_STEP = 50;           // cm between floor lines
  const GRID_HALF = 400;          // cm from the centre to the grid's edge

  const view = document.getElementById("view");
  const ctx = view.getContext("2d");
  const timeline = document.getElementById("timeline");
  const tctx = timeline.getContext("2d");
  const $ = (id) => document.getElementById(id);

  // ---- state ------------------------------------------------------------

  const avatars = new Map();      // name -> {name, colour, parents, pos, njoints, source, ...}
  let framesShown = 0, framesThisSecond = 0;
  let transitions = [];           // {key, avatar, segment, trigger, phase, connector_ms, t}
  // The bridge's uptime (the clock of /status's transitions[].t_s) against
  // ours, from the last /status; transitions are placed on it.
  let clock = null;               // {bridge: uptime_s, local: performance.now() ms}
  const bridgeNow = () => clock ? clock.bridge + (performance.now() - clock.local) / 1000 : null;

  const camera = {yaw: 0.6, pitch: 0.25, dist: 450, target: [0, 90, 0], fov: 50 * Math.PI / 180};
  let snapped = false;            // the camera jumps to the performers once, then follows

  // ---- messages -----------------------------------------------------------

  const decoder = new TextDecoder();

  function onFrame(buf) {
    const dv = new DataView(buf);
    if (buf.byteLength < 13 || dv.getUint8(0) !== 1) return;
    const source = SOURCES[dv.getUint8(1)] || "other";
    const nj = dv.getUint16(2, true);
    const t = dv.getFloat64(4, true);
    const nl = dv.getUint8(12);
    const need = 13 + nl + 2 * nj + 12 * nj;
    if (buf.byteLength < need) return;
    const name = decoder.decode(new Uint8Array(buf, 13, nl));
    let a = avatars.get(name);
    if (!a) {
      a = {name, colour: PALETTE[avatars.size % PALETTE.length], parents: null, pos: null,
           njoints: 0, source, statusSource: null, segment: null, last: 0, li: null};
      avatars.set(name, a);
      renderAvatarList();
    }
    if (a.njoints !== nj) {
      a.parents = new Int16Array(nj);
      a.pos = new Float32Array(3 * nj);
      a.njoints = nj;
    }
    let off = 13 + nl;
    for (let j = 0; j < nj; j++, off += 2) a.parents[j] = dv.getInt16(off, true);
    for (let k = 0; k < 3 * nj; k++, off += 4) a.pos[k] = dv.getFloat32(off, true);
    if (a.source !== source) { a.source = source; updateAvatarRow(a); }
    a.last = performance.now();
    a.t = t;
    framesShown++;
    framesThisSecond++;
  }

  // The same transition comes from the WebSocket and from /status: it is
  // known by its sequence number, else by its fields.
  function transitionKey(e) {
    if (typeof e.seq === "number") return "#" + e.seq;
    return [e.avatar, e.segment, e.trigger, e.phase, e.connector_ms].join("|");
  }

  // One transition; t in seconds of bridge uptime (now when not given).
  function addTransition(e, t) {
    if (!e || typeof e !== "object") return;
    const key = transitionKey(e);
    if (t == null) t = bridgeNow();
    const known = transitions.find((x) => x.key === key &&
                                   (key[0] === "#" || x.t == null || t == null || Math.abs(x.t - t) < 2));
    if (known) {
      if (known.t == null && t != null) known.t = t; // /status knows it exactly
      return;
    }
    transitions.push(Object.assign({}, e, {key, t}));
    transitions.sort((x, y) => (x.t || 0) - (y.t || 0));
    if (transitions.length > MAX_TRANSITIONS) transitions = transitions.slice(-MAX_TRANSITIONS);
    renderTransitionList();
  }

  function onText(text) {
    let m;
    try { m = JSON.parse(text); } catch (e) { return; }
    if (m.type === "transition" && m.data)
      addTransition(m.data, typeof m.data.t_s === "number" ? m.data.t_s : null);
  }

  // ---- the WebSocket, reconnecting ------------------------------------------

  let retryMs = 500;
  function connect() {
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws";
    let ws;
    try { ws = new WebSocket(url); } catch (e) { setTimeout(connect, retryMs); return; }
    ws.binaryType = "arraybuffer";
    $("ws-state").textContent = "connecting";
    ws.onopen = () => { $("ws-state").textContent = "open"; retryMs = 500; };
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") onText(ev.data);
      else onFrame(ev.data);
    };
    ws.onclose = () => {
      $("ws-state").textContent = "closed, retrying";
      setTimeout(connect, retryMs);
      retryMs = Math.min(retryMs * 2, 5000);
    };
    ws.onerror = () => { try { ws.close(); } catch (e) { /* closing anyway */ } };
  }

  // ---- the panel -----------------------------------------------------------

  function setState(s) {
    const el = $("up-state");
    el.textContent = s;
    el.className = "state " + s;
  }

  async function pollStatus() {
    try {
      const r = await fetch("/status", {cache: "no-store"});
      const st = await r.json();
      if (typeof st.uptime_s === "number") clock = {bridge: st.uptime_s, local: performance.now()};
      const up = st.upstream || {};
      setState(up.state || "unknown");
      $("fps").textContent = Math.round(up.fps || 0);
      $("clients").textContent = st.clients != null ? st.clients : 0;
      for (const av of st.avatars || []) {
        let a = avatars.get(av.name);
        if (!a) {
          a = {name: av.name, colour: PALETTE[avatars.size % PALETTE.length], parents: null,
               pos: null, njoints: 0, source: av.source, statusSource: null, segment: null,
               last: 0, li: null};
          avatars.set(av.name, a);
          renderAvatarList();
        }
        a.statusSource = av.source || null;
        a.segment = av.segment || null;
        updateAvatarRow(a);
      }
      for (const e of st.transitions || [])
        addTransition(e, typeof e.t_s === "number" ? e.t_s : null);
      document.dispatchEvent(new CustomEvent("pnbstatus", {detail: st}));
    } catch (e) {
      setState("unknown");
    }
  }

  // The next poll after this one's answer, so slow answers never pile up.
  async function pollLoop() {
    await pollStatus();
    setTimeout(pollLoop, window.pnbPollMs || 1000);
  }

  // The source shown: the frames' own when they flow, else /status's.
  function shownSource(a) {
    return performance.now() - a.last < STALE_MS ? a.source : (a.statusSource || a.source);
  }

  function renderAvatarList() {
    const ul = $("avatars");
    ul.textContent = "";
    if (!avatars.size) {
      const li = document.createElement("li");
      li.className = "none";
      li.textContent = "none yet";
      ul.appendChild(li);
      return;
    }
    for (const a of avatars.values()) {
      const li = document.createElement("li");
      li.dataset.name = a.name;
      const sw = document.createElement("span");
      sw.className = "swatch";
      sw.style.background = a.colour;
      const nm = document.createElement("span");
      nm.className = "name";
      nm.textContent = a.name;
      const src = document.createElement("span");
      src.className = "source";
      src.id = "source-" + a.name.replace(/[^A-Za-z0-9_-]/g, "_");
      const seg = document.createElement("span");
      seg.className = "segment";
      seg.id = "segment-" + a.name.replace(/[^A-Za-z0-9_-]/g, "_");
      li.append(sw, nm, seg, src);
      ul.appendChild(li);
      a.li = li;
      updateAvatarRow(a);
    }
    document.dispatchEvent(new CustomEvent("pnbavatars"));
  }

  function updateAvatarRow(a) {
    if (!a.li) return;
    const s = shownSource(a);
    const src = a.li.querySelector(".source");
    src.textContent = s || "?";
    src.className = "source " + (s || "");
    a.li.querySelector(".segment").textContent = a.segment && s !== "live" ? a.segment : "";
    a.li.classList.toggle("stale", performance.now() - a.last >= STALE_MS);
  }

  function renderTransitionList() {
    const ol = $("transitions");
    ol.textContent = "";
    for (const e of transitions.slice().reverse().slice(0, 8)) {
      const li = document.createElement("li");
      const ms = typeof e.connector_ms === "number" ? ", " + e.connector_ms.toFixed(1) + " ms" : "";
      li.textContent = (e.avatar || "?") + " \u2192 " + (e.segment || "live") +
                       " (" + (e.trigger || "?") + ms + ")";
      li.style.color = TRIGGER_COLOURS[e.trigger] || "";
      ol.appendChild(li);
    }
  }

  // ---- the camera ------------------------------------------------------------

  function resize() {
    const dpr = window.devicePixelRatio || 1;
    for (const c of [view, timeline]) {
      const w = Math.max(1, Math.round(c.clientWidth * dpr));
      const h = Math.max(1, Math.round(c.clientHeight * dpr));
      if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    }
  }

  // The camera's frame: eye, right, up, forward (unit vectors), focal length.
  function basis() {
    const cp = Math.cos(camera.pitch), sp = Math.sin(camera.pitch);
    const back = [cp * Math.sin(camera.yaw), sp, cp * Math.cos(camera.yaw)];
    const eye = camera.target.map((v, i) => v + camera.dist * back[i]);
    const f = back.map((v) => -v);
    let r = [-f[2], 0, f[0]];                       // f x (0, 1, 0)
    const rl = Math.hypot(r[0], r[2]) || 1;
    r = [r[0] / rl, 0, r[2] / rl];
    const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
    const focal = (view.height / 2) / Math.tan(camera.fov / 2);
    return {eye, r, u, f, focal};
  }

  const NEAR = 5;                 // cm in front of the eye; closer is clipped

  function toCamera(b, p) {
    const d = [p[0] - b.eye[0], p[1] - b.eye[1], p[2] - b.eye[2]];
    return [d[0] * b.r[0] + d[1] * b.r[1] + d[2] * b.r[2],
            d[0] * b.u[0] + d[1] * b.u[1] + d[2] * b.u[2],
            d[0] * b.f[0] + d[1] * b.f[1] + d[2] * b.f[2]];
  }

  function project(b, c) {
    return [view.width / 2 + b.focal * c[0] / c[2], view.height / 2 - b.focal * c[1] / c[2]];
  }

  // A 3D segment, clipped at the near plane; false when wholly behind.
  function segment(b, p, q) {
    let a = toCamera(b, p), c = toCamera(b, q);
    if (a[2] < NEAR && c[2] < NEAR) return false;
    if (a[2] < NEAR || c[2] < NEAR) {
      const s = (NEAR - a[2]) / (c[2] - a[2]);
      const m = [a[0] + s * (c[0] - a[0]), a[1] + s * (c[1] - a[1]), NEAR];
      if (a[2] < NEAR) a = m; else c = m;
    }
    const pa = project(b, a), pc = project(b, c);
    ctx.moveTo(pa[0], pa[1]);
    ctx.lineTo(pc[0], pc[1]);
    return true;
  }

  let drag = null;
  view.addEventListener("pointerdown", (e) => {
    drag = {x: e.clientX, y: e.clientY};
    view.setPointerCapture(e.pointerId);
    view.classList.add("dragging");
  });
  view.addEventListener("pointermove", (e) => {
    if (!drag) return;
    camera.yaw -= (e.clientX - drag.x) * 0.008;
    camera.pitch = Math.max(-0.2, Math.min(1.45, camera.pitch + (e.clientY - drag.y) * 0.006));
    drag = {x: e.clientX, y: e.clientY};
  });
  const endDrag = () => { drag = null; view.classList.remove("dragging"); };
  view.addEventListener("pointerup", endDrag);
  view.addEventListener("pointercancel", endDrag);
  view.addEventListener("wheel", (e) => {
    e.preventDefault();
    camera.dist = Math.max(60, Math.min(5000, camera.dist * Math.exp(e.deltaY * 0.001)));
  }, {passive: false});
  view.addEventListener("dblclick", () => {
    camera.yaw = 0.6; camera.pitch = 0.25; camera.dist = 450; snapped = false;
  });

  // The performers' centre on the floor (mean of the roots), for following.
  function performersCentre() {
    let n = 0, x = 0, z = 0;
    const now = performance.now();
    for (const a of avatars.values()) {
      if (!a.pos || now - a.last > STALE_MS) continue;
      x += a.pos[0]; z += a.pos[2]; n++;
    }
    return n ? [x / n, z / n] : null;
  }

  // ---- drawing ----------------------------------------------------------------

  function drawGrid(b) {
    const cx = Math.round(camera.target[0] / GRID_STEP) * GRID_STEP;
    const cz = Math.round(camera.target[2] / GRID_STEP) * GRID_STEP;
    ctx.lineWidth = 1;
    ctx.strokeStyle = "#2a323d";
    ctx.beginPath();
    for (let k = -GRID_HALF; k <= GRID_HALF; k += GRID_STEP) {
      segment(b, [cx + k, 0, cz - GRID_HALF], [cx + k, 0, cz + GRID_HALF]);
      segment(b, [cx - GRID_HALF, 0, cz + k], [cx + GRID_HALF, 0, cz + k]);
    }
    ctx.stroke();
    // The world axes at the origin: X red, Z blue (Y is up).
    ctx.lineWidth = 2;
    ctx.strokeStyle = "#7a3b3b";
    ctx.beginPath();
    segment(b, [0, 0, 0], [GRID_STEP * 2, 0, 0]);
    ctx.stroke();
    ctx.strokeStyle = "#3b4f7a";
    ctx.beginPath();
    segment(b, [0, 0, 0], [0, 0, GRID_STEP * 2]);
    ctx.stroke();
  }

  function drawAvatar(b, a, k, dpr) {
    if (!a.pos) return;
    const stale = performance.now() - a.last > STALE_MS;
    const P = (j) => [a.pos[3 * j], a.pos[3 * j + 1], a.pos[3 * j + 2]];
    ctx.globalAlpha = stale ? 0.3 : 1;
    // The floor shadow: each bone flattened on y = 0.
    ctx.strokeStyle = "rgba(0,0,0,0.35)";
    ctx.lineWidth = 3 * dpr;
    ctx.beginPath();
    for (let j = 0; j < a.njoints; j++) {
      const p = a.parents[j];
      if (p < 0) continue;
      const q = P(j), r = P(p);
      segment(b, [q[0], 0, q[2]], [r[0], 0, r[2]]);
    }
    ctx.stroke();
    // Bones: solid when live, dashed during a clip, haloed in a transition.
    ctx.setLineDash(a.source === "clip" ? [8 * dpr, 5 * dpr] : []);
    if (a.source === "transition") {
      ctx.strokeStyle = "rgba(255,255,255,0.35)";
      ctx.lineWidth = 9 * dpr;
      ctx.beginPath();
      for (let j = 0; j < a.njoints; j++)
        if (a.parents[j] >= 0) segment(b, P(j), P(a.parents[j]));
      ctx.stroke();
    }
    ctx.strokeStyle = a.colour;
    ctx.lineWidth = 4 * dpr;
    ctx.lineCap = "round";
    ctx.beginPath();
    for (let j = 0; j < a.njoints; j++)
      if (a.parents[j] >= 0) segment(b, P(j), P(a.parents[j]));
    ctx.stroke();
    ctx.setLineDash([]);
    // Joints, and the name above the highest one.
    ctx.fillStyle = a.colour;
    let top = null;
    for (let j = 0; j < a.njoints; j++) {
      const c = toCamera(b, P(j));
      if (c[2] < NEAR) continue;
      const s = project(b, c);
      ctx.beginPath();
      ctx.arc(s[0], s[1], (j === 0 ? 5 : 2.5) * dpr, 0, 2 * Math.PI);
      ctx.fill();
      if (!top || a.pos[3 * j + 1] > top.y) top = {y: a.pos[3 * j + 1], s};
    }
    if (top) {
      ctx.font = (12 * dpr) + "px system-ui, sans-serif";
      ctx.textAlign = "center";
      ctx.fillText(a.name + (a.source !== "live" ? " \u00b7 " + a.source : ""),
                   top.s[0], top.s[1] - (14 + 14 * k) * dpr); // stacked when they meet
    }
    ctx.globalAlpha = 1;
  }

  function drawTimeline() {
    const w = timeline.width, h = timeline.height;
    tctx.clearRect(0, 0, w, h);
    tctx.fillStyle = "#2c3540";
    for (let s = 0; s <= TIMELINE_S; s += 10) {       // a tick every 10 s
      const x = w - (s / TIMELINE_S) * w;
      tctx.fillRect(Math.round(x), h - 6, 1, 6);
    }
    const now = bridgeNow();
    transitions.forEach((e, i) => {
      // Without a time (no frames yet), markers are spaced by order.
      const age = now != null && e.t != null ? now - e.t : (transitions.length - 1 - i) * 3;
      if (age < 0 || age > TIMELINE_S) return;
      const x = w - (age / TIMELINE_S) * w;
      tctx.fillStyle = TRIGGER_COLOURS[e.trigger] || "#d8dee6";
      tctx.fillRect(Math.round(x) - 2, 4, 4, h - 12);
    });
  }

  let lastTick = performance.now();
  function frame() {
    resize();
    const dpr = window.devicePixelRatio || 1;
    if ($("follow").checked) {
      const c = performersCentre();
      if (c) {
        // Snap the first time, then ease after the performers.
        const k = snapped ? 0.05 : 1;
        camera.target[0] += k * (c[0] - camera.target[0]);
        camera.target[2] += k * (c[1] - camera.target[2]);
        snapped = true;
      }
    }
    ctx.fillStyle = "#12161c";
    ctx.fillRect(0, 0, view.width, view.height);
    const b = basis();
    drawGrid(b);
    let k = 0;
    for (const a of avatars.values()) drawAvatar(b, a, k++, dpr);
    drawTimeline();
    const now = performance.now();
    if (now - lastTick >= 1000) {
      $("frames").textContent = framesShown;
      $("view-fps").textContent = Math.round(framesThisSecond * 1000 / (now - lastTick));
      framesThisSecond = 0;
      lastTick = now;
      for (const a of avatars.values()) updateAvatarRow(a);
    }
    requestAnimationFrame(frame);
  }

  window.addEventListener("resize", resize);
  connect();
  pollLoop();
  requestAnimationFrame(frame);
})();
