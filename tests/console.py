#!/usr/bin/env python3
"""The console's checks for tests/test_console.sh, on tests/driver.py's
clients (standard library only):

    python3 tests/console.py api LOOP_HTTP CONTROL OFF_HTTP TOKEN NOTOKEN_HTTP LOG
    python3 tests/console.py browser PROFILE HTTP TEXT PLAY OUTDIR

Each prints "PASSES FAILS" as driver.py's subcommands do.
"""
import base64, http.client, json, os, socket, sys, threading, time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from driver import (HOST, WS, DevTools, check, connect, done, http_get, http_raw,  # noqa: E402
                    status_of)


def post(port, name, body, headers=None, raw_body=None, conn=None):
    """POST /api/NAME with a JSON body (or raw_body as it is): (status,
    reply object or None, seconds taken)."""
    h = {"Content-Type": "application/json"}
    h.update(headers or {})
    data = raw_body if raw_body is not None else json.dumps(body).encode()
    t0 = time.monotonic()
    r, out = post_raw(port, name, data, h, conn)
    dt = time.monotonic() - t0
    try: reply = json.loads(out)
    except ValueError: reply = None
    return r.status, reply, dt


def post_raw(port, name, data, headers, conn=None):
    c = conn or http.client.HTTPConnection(HOST, port, timeout=20)
    c.request("POST", "/api/" + name, body=data, headers=headers)
    r = c.getresponse()
    out = r.read()
    if not conn: c.close()
    return r, out


def control(port, req):
    s = connect(port)
    s.sendall((json.dumps(req) + "\n").encode())
    buf = b""
    while not buf.endswith(b"\n"):
        chunk = s.recv(65536)
        if not chunk: break
        buf += chunk
    s.close()
    return json.loads(buf)


def cmd_api(loop_http, ctl, off_http, token, notoken_http, log, off_log):
    loop_http, ctl, off_http, notoken_http = int(loop_http), int(ctl), int(off_http), int(notoken_http)

    # ---- one command path: the HTTP reply is the control channel's --------
    r, body = http_get(loop_http, "/api/library")
    lib = json.loads(body)
    names = [s["name"] for s in lib.get("library", {}).get("segments", [])]
    check(r.status == 200 and lib.get("ok") is True and "men-uchi" in names,
          "GET /api/library: %d %r" % (r.status, names))
    seg = next((s for s in lib["library"]["segments"] if s["name"] == "men-uchi"), {})
    check(len(seg.get("tags", [])) > 0, "segments have tags: %r" % seg)
    check(len(seg.get("description", "")) > 10, "segments have a description: %r" % seg.get("description"))
    check(control(ctl, {"cmd": "library"}) == lib, "the control channel's library is the same JSON")
    for req in ({"segment": "no-such-kata"}, {"segment": 3}, {"segment": "men-uchi", "at": 1}):
        code, reply, _ = post(loop_http, "cue", req)
        want = control(ctl, dict({"cmd": "cue"}, **req))
        check(code == 400 and reply == want, "cue %r: HTTP %d %r, control %r" % (req, code, reply, want))
    code, reply, _ = post(loop_http, "arm", {"segments": ["men-uchi"]})
    check(code == 200 and reply == {"ok": True, "armed": ["men-uchi"]}, "arm: %d %r" % (code, reply))
    code, reply, _ = post(loop_http, "disarm", {})
    check(code == 200 and reply == {"ok": True}, "disarm: %d %r" % (code, reply))
    code, reply, _ = post(loop_http, "frobnicate", {})
    check(code == 400 and reply == control(ctl, {"cmd": "frobnicate"}),
          "an unknown command is the control channel's error: %r" % reply)
    code, reply, _ = post(loop_http, "auth", {"token": "x"})
    check(code == 404, "/api/auth is no command: %d" % code)
    code, reply, _ = post(loop_http, "record", {"action": "stop"})
    check(code == 400 and reply == control(ctl, {"cmd": "record", "action": "stop"}),
          "record stop when not recording: %r" % reply)
    r, body = http_get(loop_http, "/api/cue")
    check(r.status == 405 and r.getheader("Allow") == "POST", "GET /api/cue: %d" % r.status)

    # ---- bodies ---------------------------------------------------------------
    code, reply, _ = post(loop_http, "cue", None, raw_body=b'{"segment":' + b'"x' * 9000 + b'"}')
    check(code == 413, "a body over 16 KiB: %d %r" % (code, reply))
    code, reply, _ = post(loop_http, "cue", None, raw_body=b"[1,2]")
    check(code == 400 and "JSON object" in reply["error"], "a body not an object: %r" % reply)
    code, reply, _ = post(loop_http, "cue", None, raw_body=b'{"segment":"men-uchi"} x')
    check(code == 400, "a body with trailing bytes: %d" % code)
    code, reply, _ = post(loop_http, "cue", {"cmd": "record", "segment": "men-uchi"})
    check(code == 400 and "path" in reply["error"], "\"cmd\" in the body: %r" % reply)
    code, reply, _ = post(loop_http, "disarm", None, headers={"Content-Type": "text/plain"},
                          raw_body=b"{}")
    check(code == 415, "a text/plain body (a cross-site form's): %d" % code)
    out, closed = http_raw(loop_http, b"POST /api/disarm HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n"
                           b"Transfer-Encoding: chunked\r\n\r\n2\r\n{}\r\n0\r\n\r\n" % loop_http)
    check(status_of(out) == 411 and closed, "a chunked body: %r" % out[:40])
    # Keep-alive over POSTs: two commands and a GET on one connection, the
    # second body split across writes.
    s = connect(loop_http)
    b = b'{"segments":["men-uchi"]}'
    s.sendall(b"POST /api/arm HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nContent-Type: application/json\r\n"
              b"Content-Length: %d\r\n\r\n%s" % (loop_http, len(b), b))
    s.sendall(b"POST /api/disarm HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nContent-Type: application/json\r\n"
              b"Content-Length: 2\r\n\r\n{" % loop_http)
    time.sleep(0.2)
    s.sendall(b"}GET /healthz HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nConnection: close\r\n\r\n" % loop_http)
    out = b""
    while True:
        chunk = s.recv(65536)
        if not chunk: break
        out += chunk
    s.close()
    check(out.count(b"HTTP/1.1 200 OK") == 3 and b'"armed":["men-uchi"]' in out and out.endswith(b"ok\n"),
          "pipelined POSTs and a GET on one connection: %r" % out[-200:])

    # ---- Host and Origin ------------------------------------------------------
    for path in ("/status", "/", "/api/library"):
        r, body = http_get(loop_http, path, headers={"Host": "rebind.example:%d" % loop_http})
        check(r.status == 403, "Host rebind.example for %s: %d" % (path, r.status))
    r, body = http_get(loop_http, "/status", headers={"Host": "localhost:%d" % loop_http})
    check(r.status == 200, "Host localhost: %d" % r.status)
    r, body = http_get(loop_http, "/status", headers={"Host": "127.0.0.1:1"})
    check(r.status == 403, "Host with another port: %d" % r.status)
    r, body = http_get(loop_http, "/status", headers={"Host": "studio.example"})
    check(r.status == 200, "Host given with --http-allow-host: %d" % r.status)
    ws = WS(loop_http, extra=b"Origin: http://rebind.example:%d\r\n" % loop_http)
    check(ws.status == 400, "a WebSocket from another page: %r" % ws.status)
    out, _ = http_raw(loop_http, b"GET /ws HTTP/1.1\r\nHost: rebind.example:%d\r\nUpgrade: websocket\r\n"
                      b"Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                      b"Sec-WebSocket-Version: 13\r\n\r\n" % loop_http)
    check(status_of(out) == 403, "a WebSocket with a foreign Host: %r" % out[:40])
    for origin in ("http://evil.example", "null", "http://127.0.0.1:%d.evil.example" % loop_http,
                   "https://127.0.0.1:%d" % loop_http):
        code, reply, _ = post(loop_http, "disarm", {}, headers={"Origin": origin})
        check(code == 403, "Origin %s: %d" % (origin, code))
    code, reply, _ = post(loop_http, "disarm", {}, headers={"Origin": "http://127.0.0.1:%d" % loop_http})
    check(code == 200, "the console's own Origin: %d" % code)
    # A burst of refusals is a line a second, not a line each; the next line
    # counts those left out.
    time.sleep(1.1)
    before = open(log).read().count("Origin is not the console's own")
    t0 = time.monotonic()
    for _ in range(40):
        post(loop_http, "disarm", {}, headers={"Origin": "http://evil.example"})
    took = time.monotonic() - t0
    time.sleep(1.1)
    post(loop_http, "disarm", {}, headers={"Origin": "http://evil.example"})
    time.sleep(0.2)
    text = open(log).read()
    lines = text.count("Origin is not the console's own") - before
    check(2 <= lines <= 3 + took, "41 refusals in %.1f s logged as %d lines" % (took + 1.1, lines))
    check("more refused, not logged" in text, "the refusals left out are counted")

    # ---- off loopback: the token ---------------------------------------------
    r, body = http_get(off_http, "/")
    check(r.status == 200, "off loopback the page stays open: %d" % r.status)
    r, body = http_get(off_http, "/api/library")
    check(r.status == 200, "and GET /api/library: %d" % r.status)
    code, reply, dt = post(off_http, "disarm", {})
    check(code == 401 and dt < 0.2, "no token: 401 at once (%d, %.0f ms)" % (code, dt * 1e3))
    code, reply, dt = post(off_http, "disarm", {}, headers={"Authorization": "Bearer " + token})
    check(code == 200 and reply == {"ok": True}, "the token: %d %r" % (code, reply))
    # Wrong tokens: the answer waits, longer each time, on one connection and
    # across connections from this address; the loop meanwhile serves others.
    c = http.client.HTTPConnection(HOST, off_http, timeout=30)
    delays = []
    quick = []
    def healthz_while():
        t0 = time.monotonic()
        r, _ = http_get(off_http, "/healthz")
        quick.append((r.status, time.monotonic() - t0))
    for i in range(3):
        t0 = time.monotonic()
        th = threading.Timer(0.1, healthz_while)
        th.start()
        r, out = post_raw(off_http, "disarm", b"{}", {"Content-Type": "application/json",
                                                      "Authorization": "Bearer wrong%d" % i}, c)
        delays.append(time.monotonic() - t0)
        th.join()
        check(r.status == 401 and json.loads(out)["error"] == "authentication failed",
              "wrong token %d: %d %r" % (i, r.status, out))
    c.close()
    check(delays[0] >= 0.2 and delays[1] >= 1.8 * delays[0] * 0.9 and delays[2] > delays[1],
          "a growing delay on one connection: %s ms" % [round(d * 1e3) for d in delays])
    t0 = time.monotonic()
    code, reply, dt = post(off_http, "disarm", {}, headers={"Authorization": "Bearer wrong-again"})
    check(code == 401 and dt > delays[2], "a new connection from the same address waits longer: "
          "%.0f ms" % (dt * 1e3))
    check(all(st == 200 and q < 0.15 for st, q in quick),
          "the loop answers others meanwhile: %s" % [(st, round(q * 1e3)) for st, q in quick])
    code, reply, dt = post(off_http, "disarm", {}, headers={"Authorization": "Bearer " + token})
    check(code == 200 and dt < 0.2, "the right token is never delayed: %d, %.0f ms" % (code, dt * 1e3))
    text = open(off_log).read()
    check(1 <= text.count("wrong token for /api/disarm") <= 3, "wrong tokens are logged, not each")

    # ---- off loopback without a token: no commands ---------------------------
    code, reply, _ = post(notoken_http, "disarm", {})
    check(code == 403 and "token" in reply["error"], "off loopback, no token: %d %r" % (code, reply))
    r, body = http_get(notoken_http, "/status")
    check(r.status == 200, "its /status stays open: %d" % r.status)
    done()


# ---- the page in Chromium -----------------------------------------------------

class Stream(threading.Thread):
    """A text client: each frame's values by avatar, with time.time() at its
    recv (the wall clock, the page's clock too: performance.timeOrigin)."""
    def __init__(self, port):
        super().__init__(daemon=True)
        self.s = connect(port, wait=5)
        self.s.settimeout(1)
        self.frames = []              # (t, avatar, values text)
        self.lock = threading.Lock()
        self.stop = False
    def run(self):
        buf = b""
        while not self.stop:
            try: chunk = self.s.recv(65536)
            except socket.timeout: continue
            except OSError: break
            if not chunk: break
            t = time.time()
            buf += chunk
            *lines, buf = buf.split(b"\n")
            with self.lock:
                for ln in lines:
                    parts = ln.strip().split(b" ", 2)
                    if len(parts) == 3:
                        self.frames.append((t, parts[1].decode(), parts[2].rstrip(b" |")))
    def since(self, t, avatar):
        with self.lock:
            return [f for f in self.frames if f[0] >= t and f[1] == avatar]


def take_frames(direct, avatar):
    return {v for _, a, v in direct.since(0, avatar)}


def wait_live(bridge, direct, avatar, timeout=15.0):
    """Waits until the bridge's last 0.3 s of avatar were all frames of the
    take (play's own stream): live, not in a clip, nor blending back after
    a hold (a loaded machine makes those).  True when it came."""
    end = time.time() + timeout
    while time.time() < end:
        now = time.time()
        recent = [v for t, a, v in bridge.since(now - 0.3, avatar)]
        known = take_frames(direct, avatar)
        if len(recent) >= 10 and all(v in known for v in recent): return True
        time.sleep(0.05)
    return False


def first_spliced(bridge, direct, t0, avatar, wait=3.0):
    """After wait seconds: the time of the first frame of avatar on the
    bridge after t0 that is no frame of the take and begins a run of at
    least 15 such frames (a transition is longer), or None."""
    time.sleep(wait)
    known = take_frames(direct, avatar)
    frames = bridge.since(t0, avatar)
    for i, (t, a, v) in enumerate(frames):
        run = frames[i:i + 15]
        if len(run) == 15 and all(w not in known for _, _, w in run): return t
    return None


def cmd_browser(profile, http, text, play, outdir):
    http = int(http)
    bridge, direct = Stream(int(text)), Stream(int(play))
    bridge.start()
    direct.start()
    page = "http://127.0.0.1:%d/" % http
    dt = DevTools(profile, page, time.time() + 20)
    def js(expr):
        r = dt.call("Runtime.evaluate", expression=expr, returnByValue=True, awaitPromise=True)
        return r["result"].get("value")
    def wait_for(expr, timeout=15):
        end = time.time() + timeout
        while time.time() < end:
            if js(expr): return True
            time.sleep(0.1)
        return False
    dt.call("Emulation.setDeviceMetricsOverride", width=1024, height=768, deviceScaleFactor=1, mobile=False)
    check(wait_for("!!document.getElementById('cue-men-uchi') && !!document.querySelector('#avatars li[data-name=Alpha]')"),
          "the page shows the library's cue buttons and the avatars")
    # Select Alpha by a tap on its row, as an operator would.
    def click(selector):
        box = js("(() => { const e = document.querySelector(%s); e.scrollIntoView({block: 'center'});"
                 " const r = e.getBoundingClientRect();"
                 " return [r.x + r.width / 2, r.y + r.height / 2]; })()" % json.dumps(selector))
        for kind in ("mousePressed", "mouseReleased"):
            dt.call("Input.dispatchMouseEvent", type=kind, x=box[0], y=box[1], button="left", clickCount=1)
    click("#avatars li[data-name=Alpha]")
    check(wait_for("document.getElementById('cue-avatar').textContent === 'Alpha'"), "Alpha selected")
    check(js("[...document.querySelectorAll('#cues kbd')].map(k => k.textContent).join('')") == "123456789",
          "the first nine cue buttons show their hotkeys")
    check(js("document.querySelector('dl.keys').textContent.includes('disarm all')"), "the hotkeys are shown")

    def transition_seen(after_seq):
        r, body = http_get(http, "/status")
        st = json.loads(body)
        return [t for t in st.get("transitions", []) if t["seq"] > after_seq and t["avatar"] == "Alpha"]
    def last_seq():
        r, body = http_get(http, "/status")
        tr = json.loads(body).get("transitions", [])
        return tr[-1]["seq"] if tr else 0

    def one_cue(how, segment, action):
        end = time.time() + 10
        while time.time() < end and not any(
                x["name"] == "Alpha" and x["source"] == "live"
                for x in json.loads(http_get(http, "/status")[1])["avatars"]):
            time.sleep(0.1)
        check(wait_live(bridge, direct, "Alpha"), "%s: Alpha is live on the stream" % how)
        seq = last_seq()
        before = time.time()
        n = js("window.pnbConsole.actions.length")
        action()
        ok = wait_for("window.pnbConsole.actions.length > %d" % n, 5)
        act = js("window.pnbConsole.actions[%d]" % n) if ok else None
        check(bool(act) and act["segment"] == segment and act["avatar"] == "Alpha" and act["via"] == how,
              "%s: the page cued %s on Alpha: %r" % (how, segment, act))
        ok = wait_for("window.pnbConsole.replies.some(r => r.name === 'cue' && r.reply.ok && r.t_ms >= %f)"
                      % (act["t_ms"] if act else 0), 5)
        check(ok, "%s: the bridge accepted the cue" % how)
        t_status = None
        end = time.time() + 3
        while time.time() < end and t_status is None:
            if transition_seen(seq): t_status = time.time()
            else: time.sleep(0.01)
        t_stream = first_spliced(bridge, direct, before, "Alpha")
        if not act or t_stream is None or t_status is None:
            known = take_frames(direct, "Alpha")
            runs = "".join("." if v in known else "x" for _, _, v in bridge.since(before, "Alpha"))
            check(False, "%s: transition in /status (%r) and on the stream (%r): frames after "
                  "the cue, . the take's, x not: %s" % (how, t_status, t_stream, runs[:600]))
            return None
        lat = t_stream - act["t_ms"] / 1000.0
        tr = transition_seen(seq)[0]
        check(tr["segment"] == segment and tr["trigger"] == "cue", "%s: /status: %r" % (how, tr))
        # The connector's own time is the model's, and grows on a loaded
        # machine; the console's path (page, HTTP, the command, the first
        # frame out) must keep within 100 ms besides it.
        model = tr.get("connector_ms", 0) / 1000.0
        check(0 <= lat and lat - model < 0.100, "%s: the stream changes %.1f ms after the %s "
              "(the connector %.1f ms of it)" % (how, lat * 1e3, how, model * 1e3))
        answered = js("window.pnbConsole.replies.find(r => r.name === 'cue' && r.t_ms >= %f).t_ms"
                      % act["t_ms"])
        print("%s: cue %s -> stream %.1f ms, of it the connector %.1f ms; the page had the "
              "HTTP reply after %.1f ms" % (how, segment, lat * 1e3, model * 1e3,
                                            answered - act["t_ms"]), file=sys.stderr)
        return lat

    # A first cue from the page, not measured: enough history for the
    # connector, and the first runs of the page's command path and of the
    # connector, slower than the rest, out of the way.
    time.sleep(1)
    n = js("window.pnbConsole.replies.length")
    click("#cue-chudan-no-kamae")
    check(wait_for("window.pnbConsole.replies.length > %d && window.pnbConsole.replies[%d].reply.ok"
                   % (n, n)), "a first cue from the page")
    end = time.time() + 10
    while time.time() < end and not any(t["segment"] == "chudan-no-kamae" for t in
                                        json.loads(http_get(http, "/status")[1]).get("transitions", [])):
        time.sleep(0.1)
    one_cue("click", "men-uchi", lambda: click("#cue-men-uchi"))
    # The clip plays out and Alpha is live again, and has been for a while.
    end = time.time() + 10
    while time.time() < end:
        r, body = http_get(http, "/status")
        a = [x for x in json.loads(body)["avatars"] if x["name"] == "Alpha"]
        if a and a[0]["source"] == "live": break
        time.sleep(0.1)
    time.sleep(1)
    # Hotkey 6 is the sixth segment.
    sixth = js("document.querySelectorAll('#cues button')[5].id.slice(4)")
    def key6():
        for kind in ("keyDown", "keyUp"):
            dt.call("Input.dispatchKeyEvent", type=kind, key="6", code="Digit6", text="6" if kind == "keyDown" else "",
                    windowsVirtualKeyCode=54)
    one_cue("key", sixth, key6)

    # Arm: Beta plays men-uchi over and over; its meter must move.
    click("#avatars li[data-name=Beta]")
    check(wait_for("document.getElementById('cue-avatar').textContent === 'Beta'"), "Beta selected")
    click("#arm-men-uchi")
    check(wait_for("document.getElementById('arm-men-uchi').getAttribute('aria-pressed') === 'true'"),
          "men-uchi armed from the page")
    # Beta's loop and the arm are not in step, and a loaded machine starts the
    # kata late: watch for up to 30 s, and judge what the meter showed by then.
    def meter_moves(vals):
        steps = sum(1 for a, b in zip(vals, vals[1:]) if abs(a - b) > 0.02)
        return (len(vals) >= 10 and max(vals) >= 0.4 and max(vals) - min(vals) >= 0.3 and
                steps >= 2), steps
    t_arm = time.time()
    vals = []
    while time.time() < t_arm + 30:
        time.sleep(1)
        vals = js("window.pnbConsole.meters['men-uchi'] || []") or []
        if time.time() >= t_arm + 10 and meter_moves(vals)[0]: break
    check(len(vals) >= 10, "the meter was updated %d times in %.0f s" % (len(vals), time.time() - t_arm))
    if vals:
        ok, steps = meter_moves(vals)
        check(ok,
              "the meter moves while the kata plays: min %.2f max %.2f, %d changes"
              % (min(vals), max(vals), steps))
        print("meter: %d values, min %.2f max %.2f" % (len(vals), min(vals), max(vals)),
              file=sys.stderr)
    r, body = http_get(http, "/status")
    st = json.loads(body)
    det = [t for t in st.get("transitions", []) if t["trigger"] == "detect" and t["avatar"] == "Beta"]
    print("the detector fired %d times on Beta" % len(det), file=sys.stderr)
    js("document.getElementById('panel').scrollTop = 0")
    time.sleep(0.3)
    png = base64.b64decode(dt.call("Page.captureScreenshot", format="png")["data"])
    open(outdir + "/console.png", "wb").write(png)
    # Space disarms all.
    dt.call("Input.dispatchKeyEvent", type="keyDown", key=" ", code="Space", text=" ", windowsVirtualKeyCode=32)
    dt.call("Input.dispatchKeyEvent", type="keyUp", key=" ", code="Space", windowsVirtualKeyCode=32)
    check(wait_for("document.getElementById('arm-men-uchi').getAttribute('aria-pressed') === 'false'"),
          "Space disarmed")
    r, body = http_get(http, "/status")
    check(json.loads(body)["splice"]["armed"] == [], "the bridge has nothing armed")
    # R starts a recording of the selected avatar with the name typed, R
    # stops it.
    click("#avatars li[data-name=Alpha]")
    check(wait_for("document.getElementById('cue-avatar').textContent === 'Alpha'"), "Alpha selected")
    js("document.getElementById('rec-name').value = 'console-take.bvh'")
    def key_r():
        n = js("window.pnbConsole.replies.length")
        dt.call("Input.dispatchKeyEvent", type="keyDown", key="r", code="KeyR", text="r", windowsVirtualKeyCode=82)
        dt.call("Input.dispatchKeyEvent", type="keyUp", key="r", code="KeyR", windowsVirtualKeyCode=82)
        ok = wait_for("window.pnbConsole.replies.length > %d" % n)
        return js("window.pnbConsole.replies[%d]" % n) if ok else None
    rep = key_r()
    check(rep is not None and rep["name"] == "record", "R sent the record command: %r" % rep)
    # The bridge measures the rate from bunched arrivals too (a loaded
    # machine), so the recording always starts.
    # /status names the file with record_dir before it.
    check(wait_for("/^recording .*console-take\\.bvh/.test(document.getElementById('rec-state').textContent)"),
          "R started recording: %r" % js("document.getElementById('console-msg').textContent"))
    r, body = http_get(http, "/status")
    rec = json.loads(body)["recording"]
    check(rec is not None and rec["path"].endswith("console-take.bvh") and rec["avatar"] == "Alpha",
          "the bridge records Alpha: %r" % rec)
    time.sleep(1)
    rep = key_r()
    check(wait_for("document.getElementById('rec-state').textContent === 'not recording'"), "R stopped it")
    check(rep is not None and rep["reply"].get("frames", 0) > 60, "the stop's reply counts the frames: %r" % rep)
    recorded = True
    open(outdir + "/recorded", "w").write("1" if recorded else "0")
    # Layout: nothing of the panel is cut off sideways at 1024x768.
    over = js("[...document.querySelectorAll('#panel *')].filter(e => e.getBoundingClientRect().right > 1024.5).length")
    check(over == 0, "the panel fits 1024 px: %r elements past the edge" % over)
    small = js("[...document.querySelectorAll('#panel button')].filter(b => b.offsetParent && b.getBoundingClientRect().height < 36).length")
    check(small == 0, "every button is at least 36 px tall (touch): %r smaller" % small)
    bridge.stop = direct.stop = True
    done()


COMMANDS = {"api": cmd_api, "browser": cmd_browser}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    COMMANDS[sys.argv[1]](*sys.argv[2:])
