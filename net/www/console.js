// The operator's console on top of the viewer (viewer.js): a button per
// library segment to cue it on the selected avatar, arm and disarm with the
// detector's live match as a meter, recording, and hotkeys.  Every action is
// a POST to /api/NAME with the control channel's JSON (net/http.h); off
// loopback the bridge asks for the control token, which is entered once and
// kept in this tab's sessionStorage.  The panel's figures come from the
// viewer's /status polls ("pnbstatus" events).
(function () {
  "use strict";

  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = "pnbridge.token";
  const LIBRARY_MS = 15000;       // the library is read again this often (it may be reloaded)
  const ARMED_POLL_MS = 250;      // /status this often while a meter has something to show

  let segments = [];              // [{name, tags, description, seconds}] from /api/library
  let selected = null;            // the avatar cues go to; null: the first
  let avatarNames = [];
  let armed = [];
  let recording = null;           // /status's recording object, or null
  // For tests and the curious: the actions' times (ms on the wall clock:
  // performance.timeOrigin + the event's timeStamp) and the meters' values.
  const record = {actions: [], meters: {}, replies: []};
  window.pnbConsole = record;

  function say(text, bad) {
    const el = $("console-msg");
    el.textContent = text;
    el.className = bad ? "bad" : "";
  }

  function safeId(s) { return s.replace(/[^A-Za-z0-9_-]/g, "_"); }

  // A new element with its class, id and text (each may be left out).
  function el(tag, cls, id, text) {
    const e = document.createElement(tag);
    if (cls) e.className = cls;
    if (id) e.id = id;
    if (text != null) e.textContent = text;
    return e;
  }

  // ---- the command path --------------------------------------------------

  async function command(name, body) {
    const headers = {"Content-Type": "application/json"};
    const token = sessionStorage.getItem(TOKEN_KEY);
    if (token) headers.Authorization = "Bearer " + token;
    let r, reply;
    try {
      r = await fetch("/api/" + name, {method: "POST", headers, cache: "no-store",
                                       body: JSON.stringify(body || {})});
      reply = await r.json();
    } catch (e) {
      say(name + ": no answer from the bridge", true);
      return null;
    }
    record.replies.push({name, status: r.status, reply, t_ms: performance.timeOrigin + performance.now()});
    if (r.status === 401) {
      if (token) sessionStorage.removeItem(TOKEN_KEY);
      $("token-box").hidden = false;
      $("token").focus();
      say(token ? "wrong token: enter it again" : "this console needs the control token", true);
      return null;
    }
    if (!reply.ok) {
      say(name + ": " + (reply.error || "refused"), true);
      return null;
    }
    return reply;
  }

  $("token-box").addEventListener("submit", (e) => {
    e.preventDefault();
    const t = $("token").value.trim();
    if (!t) return;
    sessionStorage.setItem(TOKEN_KEY, t);
    $("token").value = "";
    $("token-box").hidden = true;
    say("token kept for this tab");
  });

  // ---- cue -------------------------------------------------------------------

  async function cue(seg, ev, via) {
    const avatar = selected || avatarNames[0];
    record.actions.push({kind: "cue", segment: seg, avatar: avatar || null, via,
                         t_ms: performance.timeOrigin + (ev ? ev.timeStamp : performance.now())});
    const body = {segment: seg};
    if (avatar) body.avatar = avatar;
    const reply = await command("cue", body);
    if (reply) say("cued " + reply.segment + " on " + reply.avatar);
  }

  // ---- arm ---------------------------------------------------------------------

  async function setArmed(list) {
    const reply = list.length ? await command("arm", {segments: list}) : await command("disarm");
    if (!reply) return;
    armed = list.length ? (reply.armed || list) : [];
    say(armed.length ? "armed: " + armed.join(", ") : "disarmed");
    renderArmed();
  }

  function toggleArm(seg) {
    setArmed(armed.includes(seg) ? armed.filter((s) => s !== seg) : armed.concat([seg]));
  }

  function renderArmed() {
    for (const s of segments) {
      const b = $("arm-" + safeId(s.name));
      if (!b) continue;
      const on = armed.includes(s.name);
      b.setAttribute("aria-pressed", on ? "true" : "false");
      b.textContent = on ? "armed" : "arm";
    }
    window.pnbPollMs = armed.length ? ARMED_POLL_MS : 1000;
  }

  // ---- recording ---------------------------------------------------------------

  function defaultName() {
    const d = new Date(), p = (n) => String(n).padStart(2, "0");
    return "take-" + d.getFullYear() + p(d.getMonth() + 1) + p(d.getDate()) + "-" +
           p(d.getHours()) + p(d.getMinutes()) + p(d.getSeconds()) + ".bvh";
  }

  async function toggleRecording(ev, via) {
    record.actions.push({kind: "record", via, t_ms: performance.timeOrigin + (ev ? ev.timeStamp : performance.now())});
    if (recording) {
      const reply = await command("record", {action: "stop"});
      if (reply) { recording = null; say("recording stopped: " + reply.frames + " frames"); }
    } else {
      const input = $("rec-name");
      if (!input.value.trim()) input.value = defaultName();
      const body = {action: "start", path: input.value.trim()};
      if (selected) body.avatar = selected;
      const reply = await command("record", body);
      if (reply) { recording = {path: reply.path, frames: 0}; say("recording " + reply.path); }
    }
    renderRecording();
  }

  function renderRecording() {
    $("rec-toggle").querySelector("span").textContent = recording ? "stop" : "start";
    $("rec-toggle").classList.toggle("on", !!recording);
    $("rec-state").textContent = recording
      ? "recording " + recording.path + (recording.frames ? " (" + recording.frames + " frames)" : "")
      : "not recording";
  }

  // ---- the library -------------------------------------------------------------

  function renderLibrary() {
    const cues = $("cues"), det = $("detect");
    cues.textContent = "";
    det.textContent = "";
    if (!segments.length) cues.appendChild(el("span", "none", null, "the library is empty"));
    segments.forEach((s, i) => {
      const id = safeId(s.name);
      const b = el("button", "btn cue", "cue-" + id);
      b.type = "button";
      b.title = s.description || s.name;
      if (i < 9) b.appendChild(el("kbd", null, null, String(i + 1)));
      b.appendChild(document.createTextNode(" " + s.name));
      b.addEventListener("click", (ev) => cue(s.name, ev, "click"));
      cues.appendChild(b);

      const a = el("button", "btn arm", "arm-" + id);
      a.type = "button";
      a.addEventListener("click", () => toggleArm(s.name));
      const meter = el("div", "meter");
      meter.setAttribute("role", "meter");
      meter.setAttribute("aria-label", s.name + " live match");
      meter.appendChild(el("div", "fill", "meter-" + id));
      const li = el("li");
      li.append(a, el("span", "name", null, s.name), meter, el("span", "cost", "cost-" + id));
      det.appendChild(li);
    });
    renderArmed();
  }

  async function loadLibrary() {
    try {
      const r = await fetch("/api/library", {cache: "no-store"});
      const reply = await r.json();
      const lib = reply.library || {};
      const next = (lib.segments || []).map((s) => ({name: s.name, tags: s.tags || [],
                                                    description: s.description || "",
                                                    seconds: s.seconds}));
      if (JSON.stringify(next) !== JSON.stringify(segments)) {
        segments = next;
        renderLibrary();
      }
      if (lib.reason && !segments.length) say("no splicing: " + lib.reason, true);
    } catch (e) {
      say("the library could not be read", true);
    }
  }

  // ---- the avatars and the meters, from /status ---------------------------------

  function renderSelection() {
    for (const li of document.querySelectorAll("#avatars li[data-name]"))
      li.classList.toggle("selected", li.dataset.name === (selected || avatarNames[0]));
    $("cue-avatar").textContent = selected || avatarNames[0] || "the first avatar";
  }

  $("avatars").addEventListener("click", (e) => {
    const li = e.target.closest("li[data-name]");
    if (!li) return;
    selected = li.dataset.name;
    renderSelection();
  });
  document.addEventListener("pnbavatars", renderSelection);

  document.addEventListener("pnbstatus", (e) => {
    const st = e.detail || {};
    avatarNames = (st.avatars || []).map((a) => a.name);
    if (selected && !avatarNames.includes(selected)) selected = null;
    renderSelection();
    const sp = st.splice || {};
    if (Array.isArray(sp.armed) && JSON.stringify(sp.armed) !== JSON.stringify(armed)) {
      armed = sp.armed;
      renderArmed();
    }
    recording = st.recording || null;
    renderRecording();
    // The meters show the selected avatar's match: full at the detector's
    // threshold (where it fires), empty while it cannot compare.
    const av = (st.avatars || []).find((a) => a.name === (selected || avatarNames[0]));
    const m = av && av.match;
    for (const s of segments) {
      const fill = $("meter-" + safeId(s.name)), label = $("cost-" + safeId(s.name));
      if (!fill) continue;
      const cost = m && m.costs ? m.costs[s.name] : null;
      const v = typeof cost === "number" && cost > 0 ? Math.min(1, m.threshold / cost) : 0;
      fill.style.width = (100 * v).toFixed(1) + "%";
      fill.classList.toggle("hit", v >= 1);
      label.textContent = typeof cost === "number" ? cost.toFixed(2) : "";
      if (armed.includes(s.name)) (record.meters[s.name] = record.meters[s.name] || []).push(v);
    }
  });

  // ---- hotkeys -----------------------------------------------------------------

  document.addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey || e.repeat) return;
    const t = e.target;
    if (t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.isContentEditable)) return;
    if (e.key >= "1" && e.key <= "9") {
      const s = segments[e.key.charCodeAt(0) - 49];
      if (s) { e.preventDefault(); cue(s.name, e, "key"); }
    } else if (e.key === " ") {
      e.preventDefault(); // not a scroll, nor a click of the focused button
      record.actions.push({kind: "disarm", via: "key", t_ms: performance.timeOrigin + e.timeStamp});
      setArmed([]);
    } else if (e.key === "r" || e.key === "R") {
      e.preventDefault();
      toggleRecording(e, "key");
    }
  });

  $("disarm-all").addEventListener("click", () => setArmed([]));
  $("rec-toggle").addEventListener("click", (ev) => toggleRecording(ev, "click"));

  loadLibrary();
  setInterval(loadLibrary, LIBRARY_MS);
})();
