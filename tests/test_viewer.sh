#!/bin/bash
# The live browser viewer end to end: `pnbridge play` streams a real Axis
# Neuron take as two avatars, `pnbridge run --http` serves the page and the
# WebSocket.  Checked: the page and its files, 404, bad upgrades (400 with
# the reason), a real WebSocket client (python3 stdlib: handshake, frames
# with 59 joints whose bone lengths stay fixed, at most 60 frames a second
# per avatar, ping/pong, the close handshake), an unmasked frame (1002),
# an oversize message (1009), garbage, abrupt disconnects, the 16-viewer
# limit (503), a slow reader that gets the newest frame instead of a
# backlog, a viewer that never answers pings (closed), the displacement +
# reference layout, and headless Chromium: a skeleton drawn on the canvas
# and the panel showing "receiving" and the stream's fps.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
if ! command -v python3 >/dev/null; then
    echo "SKIP: python3 not found"
    exit 77
fi
take=${PNB_SHARED_DATA:-../shared/data}/axis-neuron/goldnotch-take-120fps-nodisp.bvh
if [ ! -f "$take" ]; then
    echo "SKIP: shared data not found ($take)"
    exit 77
fi
tmp=${PNB_TEST_TMP:-/tmp}/viewer.$$
. "$(dirname "$0")/lib.sh"
addpy() { # addpy FILE: the checker's pass and fail counts
    local p f
    if read -r p f <"$1" 2>/dev/null; then
        pass=$((pass + p)) fail=$((fail + f))
    else
        fail=$((fail + 1))
        echo "FAIL: $1 gave no counts" >&2
    fi
}

read -r up http http2 < <(free_ports 3)


"$bin" play --port "$up" --loop --avatar Alpha "$take" --multi "$take" --avatar Beta \
    2>"$tmp/play.err" &
play_pid=$!
pids+=($play_pid)
"$bin" run --upstream "127.0.0.1:$up" --listen off --control off --http "127.0.0.1:$http" \
    --log-level info 2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)
# A second daemon with a short ping period, for the ping timeout alone.
PNB_WS_PING_MS=300 "$bin" run --upstream "127.0.0.1:$up" --listen off --control off \
    --http "127.0.0.1:$http2" --log-level info 2>"$tmp/run2.err" &
run2_pid=$!
pids+=($run2_pid)
check "the daemon serves HTTP" wait_port "$http"
check "the second daemon serves HTTP" wait_port "$http2"

# The WebSocket client and the checks, shared by the steps below.
cat >"$tmp/wslib.py" <<'EOF'
import base64, hashlib, http.client, json, os, random, socket, struct, sys, time
passes = fails = 0
def check(cond, what):
    global passes, fails
    if cond: passes += 1
    else:
        fails += 1
        print("FAIL:", what, file=sys.stderr)
def done():
    print("%d %d" % (passes, fails))

GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
rng = random.Random(6455)

class WS:
    """A minimal RFC 6455 client: masked frames out, frames in."""
    def __init__(self, port, extra=b"", rcvbuf=None, answer_pings=True, path=b"/ws"):
        self.s = socket.socket()
        if rcvbuf: self.s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.s.settimeout(5)
        self.s.connect(("127.0.0.1", port))
        self.key = base64.b64encode(bytes(rng.randrange(256) for _ in range(16)))
        self.s.sendall(b"GET %s HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
                       b"Connection: Upgrade\r\nSec-WebSocket-Key: %s\r\n"
                       b"Sec-WebSocket-Version: 13\r\n%s\r\n" % (path, port, self.key, extra))
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            d = self.s.recv(4096)
            if not d: break
            self.buf += d
        self.head, _, self.buf = self.buf.partition(b"\r\n\r\n")
        self.status = int(self.head.split(b" ")[1]) if self.head.startswith(b"HTTP/1.1 ") else 0
        self.answer_pings = answer_pings
        self.pings = 0
    def accept_ok(self):
        want = base64.b64encode(hashlib.sha1(self.key + GUID).digest())
        return b"\r\nSec-WebSocket-Accept: " + want + b"\r\n" in self.head + b"\r\n"
    def _need(self, n):
        while len(self.buf) < n:
            d = self.s.recv(65536)
            if not d: raise EOFError
            self.buf += d
    def frame(self):
        """(fin, opcode, payload) of the next frame; EOFError when closed."""
        self._need(2)
        b0, b1 = self.buf[0], self.buf[1]
        if b1 & 0x80: raise ValueError("server frame masked")
        n, at = b1 & 0x7F, 2
        if n == 126:
            self._need(4); n, at = struct.unpack(">H", self.buf[2:4])[0], 4
        elif n == 127:
            self._need(10); n, at = struct.unpack(">Q", self.buf[2:10])[0], 10
        self._need(at + n)
        p, self.buf = self.buf[at:at + n], self.buf[at + n:]
        return b0 >> 7, b0 & 0x0F, p
    def next(self, want):
        """The next frame of opcode want, answering pings on the way."""
        while True:
            fin, op, p = self.frame()
            if op == 9:
                self.pings += 1
                if self.answer_pings: self.send(10, p)
                if want == 9: return p
                continue
            if op == want or op == 8: return op, p
    def send(self, op, payload=b"", mask=True, fin=True):
        n = len(payload)
        h = bytes([(0x80 if fin else 0) | op])
        m = 0x80 if mask else 0
        if n <= 125: h += bytes([m | n])
        elif n <= 0xFFFF: h += bytes([m | 126]) + struct.pack(">H", n)
        else: h += bytes([m | 127]) + struct.pack(">Q", n)
        if mask:
            k = bytes(rng.randrange(256) for _ in range(4))
            payload = bytes(b ^ k[i & 3] for i, b in enumerate(payload))
            h += k
        self.s.sendall(h + payload)
    def until_close(self, timeout=5):
        """The close frame's code (None if none came) and whether TCP closed."""
        self.s.settimeout(timeout)
        code = None
        try:
            while True:
                fin, op, p = self.frame()
                if op == 8:
                    code = struct.unpack(">H", p[:2])[0] if len(p) >= 2 else 1005
                    break
        except (EOFError, OSError): return code, True
        try:
            while self.s.recv(65536): pass
            return code, True
        except socket.timeout: return code, False
        except OSError: return code, True
    def close(self): self.s.close()

def parse_frame(p):
    """A binary viewer frame (net/viewer.h): dict, or None."""
    if len(p) < 13 or p[0] != 1: return None
    src, nj = p[1], struct.unpack_from("<H", p, 2)[0]
    t = struct.unpack_from("<d", p, 4)[0]
    nl = p[12]
    name = p[13:13 + nl].decode()
    at = 13 + nl
    if len(p) != at + 14 * nj: return None
    par = struct.unpack_from("<%dh" % nj, p, at)
    pos = struct.unpack_from("<%df" % (3 * nj), p, at + 2 * nj)
    return {"source": src, "nj": nj, "t": t, "name": name, "parents": par,
            "pos": [pos[3 * j:3 * j + 3] for j in range(nj)]}

def bone_lengths(f):
    out = []
    for j, p in enumerate(f["parents"]):
        if p < 0: continue
        a, b = f["pos"][j], f["pos"][p]
        out.append(sum((a[k] - b[k]) ** 2 for k in range(3)) ** 0.5)
    return out

def get(port, path, method="GET", headers=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    c.request(method, path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    c.close()
    return r, body

def raw(port, data, timeout=5):
    s = socket.create_connection(("127.0.0.1", port), timeout)
    s.sendall(data)
    out = b""
    try:
        while True:
            d = s.recv(65536)
            if not d: break
            out += d
    except OSError: pass
    s.close()
    return out
EOF

# ---- 1. pages, errors, a real client, limits, slow readers -------------------
python3 - "$http" "$tmp" >"$tmp/py1.out" <<'EOF'
import sys
sys.path.insert(0, sys.argv[2])
from wslib import *
port = int(sys.argv[1])

# The page and its files, embedded in the binary.
r, body = get(port, "/")
check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/html"), "/ is HTML")
for needle in [b'id="view"', b'id="up-state"', b'id="fps"', b'id="clients"', b'id="avatars"',
               b'id="timeline"', b'src="/viewer.js"', b'href="/viewer.css"', b'href="/status"']:
    check(needle in body, "/ holds %r" % needle)
check(b"http://" not in body.replace(b'href="http', b"") and b"cdn" not in body.lower(),
      "/ loads nothing from elsewhere")
r2, body2 = get(port, "/index.html")
check(r2.status == 200 and body2 == body, "/index.html is /")
r, js = get(port, "/viewer.js")
check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/javascript"),
      "/viewer.js: %d %r" % (r.status, r.getheader("Content-Type")))
check(int(r.getheader("Content-Length", "-1")) == len(js) and b"WebSocket" in js, "/viewer.js body")
r, css = get(port, "/viewer.css")
check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/css"), "/viewer.css")
r, b = get(port, "/viewer.js", method="HEAD")
check(r.status == 200 and b == b"" and int(r.getheader("Content-Length")) == len(js), "HEAD /viewer.js")
for path in ["/nope", "/ws/", "/viewer.jsx", "/www/viewer.js", "/../viewer.js"]:
    r, b = get(port, path)
    check(r.status == 404, "%s: 404 (%d)" % (path, r.status))

# Bad upgrades: 400 with the reason, and a close.
base = b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1:%d\r\n" % port
key = b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
for req, reason in [
        (base + b"\r\n", b"Upgrade"),
        (base + b"Upgrade: websocket\r\nConnection: Upgrade\r\n" + key + b"\r\n", b"Version"),
        (base + b"Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 8\r\n"
         + key + b"\r\n", b"Version"),
        (base + b"Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
         b"Sec-WebSocket-Key: short\r\n\r\n", b"Key"),
        (base + b"Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\n"
         + key + b"Origin: http://elsewhere.example\r\n\r\n", b"Origin")]:
    out = raw(port, req)
    check(out.startswith(b"HTTP/1.1 400 "), "bad upgrade -> 400: %r" % out[:40])
    check(reason in out.split(b"\r\n\r\n", 1)[-1], "400 says why (%r): %r" % (reason, out[-80:]))
out = raw(port, base + b"Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 9\r\n"
          + key + b"\r\n")
check(b"\r\nSec-WebSocket-Version: 13\r\n" in out, "a wrong version is told the right one")

# A real client: 101, the hello, then frames of both avatars.
ws = WS(port, extra=b"Origin: http://127.0.0.1:%d\r\n" % port)
check(ws.status == 101, "upgrade -> 101 (%r)" % ws.head[:40])
check(ws.accept_ok(), "Sec-WebSocket-Accept is right")
op, p = ws.next(1)
hello = json.loads(p) if op == 1 else {}
check(hello.get("type") == "hello" and hello.get("max_fps") == 60, "hello first: %r" % p[:80])
frames = {}
t0 = time.time()
while time.time() - t0 < 3.0:
    op, p = ws.next(2)
    f = parse_frame(p)
    check(f is not None, "a frame parses (%d bytes)" % len(p))
    if f: frames.setdefault(f["name"], []).append((time.time(), f))
check(sorted(frames) == ["Alpha", "Beta"], "frames of both avatars: %r" % sorted(frames))
for name, fl in frames.items():
    f = fl[-1][1]
    check(f["nj"] == 59 and f["source"] == 0, "%s: 59 joints, live (%d, %d)" % (name, f["nj"], f["source"]))
    check(f["parents"][0] == -1 and all(0 <= f["parents"][j] < j for j in range(1, 59)),
          "%s: parents form the PN tree" % name)
    ys = [q[1] for q in f["pos"]]
    check(100 < max(ys) - min(ys) < 220, "%s: a standing figure %.1f cm tall" % (name, max(ys) - min(ys)))
    # FK keeps bone lengths: the same in every frame.
    L0, L1 = bone_lengths(fl[0][1]), bone_lengths(f)
    check(max(abs(a - b) for a, b in zip(L0, L1)) < 0.05, "%s: bone lengths fixed" % name)
    ts = [x[1]["t"] for x in fl]
    check(all(b > a for a, b in zip(ts, ts[1:])), "%s: t increases" % name)
    # The 120 fps stream reaches the browser at 60 fps, never more; and
    # every other frame at least, so it is not starved either.
    span = fl[-1][0] - fl[0][0]
    rate = (len(fl) - 1) / span if span > 0 else 0
    check(50 <= rate <= 61, "%s: %.1f frames/s to the browser" % (name, rate))
    in2 = sum(1 for x in fl if fl[0][0] + 0.5 <= x[0] < fl[0][0] + 2.5)
    check(in2 <= 2 * 60 + 2, "%s: %d frames in 2 s" % (name, in2))

# Ping -> pong with the same payload, among the frames.
ws.send(9, b"ping-6455")
op, p = ws.next(10)
check(op == 10 and p == b"ping-6455", "pong echoes the ping: %r" % p)
# A text message from the browser is read and ignored; the stream goes on.
ws.send(1, b'{"hello":"server"}')
op, p = ws.next(2)
check(op == 2, "frames go on after a client message")
# The close handshake: our close 1000 comes back, then the server closes TCP.
ws.send(8, struct.pack(">H", 1000) + b"bye")
code, closed = ws.until_close()
check(code == 1000 and closed, "close handshake: code %r, closed %r" % (code, closed))
ws.close()

# An unmasked client frame: close 1002.
ws = WS(port)
ws.send(1, b"not masked", mask=False)
code, closed = ws.until_close()
check(code == 1002 and closed, "unmasked frame: %r %r" % (code, closed))
ws.close()
# An oversize message: close 1009.
ws = WS(port)
ws.send(2, bytes(5000))
code, closed = ws.until_close()
check(code == 1009 and closed, "oversize message: %r %r" % (code, closed))
ws.close()
# Fragments that add up past the cap, with a ping between them.
ws = WS(port)
ws.send(2, bytes(3000), fin=False)
ws.send(9, b"mid")
ws.send(0, bytes(3000), fin=True)
code, closed = ws.until_close()
check(code == 1009 and closed, "oversize fragmented message: %r %r" % (code, closed))
ws.close()
# A flood of input (a viewer sends only pongs): close 1008.
ws = WS(port)
try:
    for _ in range(40): ws.send(2, bytes(4000))
except OSError: pass
code, closed = ws.until_close()
check(code == 1008 and closed, "input flood: %r %r" % (code, closed))
ws.close()
# Garbage after the handshake.
ws = WS(port)
ws.s.sendall(bytes(rng.randrange(256) for _ in range(3000)))
code, closed = ws.until_close()
check(closed, "garbage: closed (code %r)" % code)
ws.close()
# Abrupt disconnects: RST right after the handshake, and mid-frame.
for cut in [0, 3]:
    ws = WS(port)
    if cut: ws.s.sendall(b"\x82\xfe\x10")
    ws.s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    ws.close()

# The limit: 16 viewers; the 17th gets 503; once one leaves, room again.
many = [WS(port) for _ in range(16)]
check(all(w.status == 101 for w in many), "16 viewers: %r" % [w.status for w in many])
extra = WS(port)
check(extra.status == 503, "the 17th viewer gets 503 (%d)" % extra.status)
extra.close()
for w in many: w.close()
time.sleep(0.3)
again = WS(port)
check(again.status == 101, "room again once they left (%d)" % again.status)
again.close()

# A slow reader (tiny receive buffer, 3 s without reading) gets the newest
# frames afterwards, not a 3 s backlog: the frames it then reads jump
# forward in time, and it is close to live within a few frames.
slow = WS(port, rcvbuf=4096)
op, p = slow.next(1)
time.sleep(3.0)
ts = []
t_end = time.time() + 1.5
while time.time() < t_end:
    op, p = slow.next(2)
    f = parse_frame(p)
    if f and f["name"] == "Alpha": ts.append((time.time(), f["t"]))
gaps = [b[1] - a[1] for a, b in zip(ts, ts[1:])]
check(gaps and max(gaps) > 1.0, "the slow reader skipped ahead (largest gap %.2f s)"
      % (max(gaps) if gaps else 0))
# After the skip, frames arrive as they are made: over the last second
# read, the stream time advanced like the wall clock.
late = [x for x in ts if x[0] > ts[-1][0] - 1.0] if ts else []
adv = (late[-1][1] - late[0][1]) / (late[-1][0] - late[0][0]) if len(late) > 2 else 0
check(0.8 < adv < 1.2, "the slow reader then keeps pace (%.2f s/s)" % adv)
slow.close()

# After all that, the daemon still serves.
r, body = get(port, "/healthz")
check(r.status == 200, "still healthy (%d)" % r.status)
ws = WS(port)
op, p = ws.next(2)
check(op == 2 and parse_frame(p) is not None, "and still streams frames")
ws.close()
done()
EOF
addpy "$tmp/py1.out"

# ---- 2. a viewer that never answers pings is closed; one that does stays -----
python3 - "$http2" "$tmp" >"$tmp/py2.out" <<'EOF'
import sys
sys.path.insert(0, sys.argv[2])
from wslib import *
port = int(sys.argv[1])
good, mute = WS(port), WS(port, answer_pings=False)
t0 = time.time()
closed_at = None
while time.time() - t0 < 2.5:
    good.next(2)
    if closed_at is None:
        try:
            mute.s.settimeout(0.01)
            fin, op, p = mute.frame()
            if op == 8: closed_at = time.time() - t0
        except socket.timeout: pass
        except (EOFError, OSError): closed_at = time.time() - t0
check(good.pings >= 4, "pings come every 300 ms (%d in 2.5 s)" % good.pings)
check(closed_at is not None and closed_at < 1.5,
      "no pong: closed after %s s" % (None if closed_at is None else "%.2f" % closed_at))
op, p = good.next(2)
check(op == 2, "the viewer that answers stays")
good.close()
mute.close()
done()
EOF
addpy "$tmp/py2.out"
check "the ping timeout is logged" grep -q "ws: .*no pong" "$tmp/run2.err"

# ---- 3. headless Chromium draws the skeleton and fills the panel -------------
chrome=""
for c in chromium chromium-browser google-chrome; do
    if command -v "$c" >/dev/null; then chrome=$c; break; fi
done
if [ -z "$chrome" ]; then
    echo "SKIP (part): chromium not found; the browser checks did not run"
    skipped_browser=1
else
    skipped_browser=0
    # One browser, driven over the DevTools protocol in real time: the
    # page is read until it has shown frames (at most 20 s), then captured.
    # (--virtual-time-budget ran the page's clock ahead of the WebSocket,
    # so a dump could come before the first frame did.)
    "$chrome" --headless --no-sandbox --disable-gpu --hide-scrollbars --no-first-run \
        --user-data-dir="$tmp/chrome" --window-size=1100,700 --remote-debugging-port=0 \
        "http://127.0.0.1:$http/" >"$tmp/chrome.log" 2>&1 &
    chrome_pid=$!
    pids+=($chrome_pid)
    python3 - "$tmp/chrome" "$http" "$tmp" >"$tmp/py3.out" <<'EOF'
import base64, struct, sys, zlib
sys.path.insert(0, sys.argv[3])
from wslib import *
def png_rgb(path):
    """Width, height and rows of (r, g, b) from a PNG: 8-bit RGB or RGBA,
    not interlaced (what Chromium writes), stdlib only."""
    data = open(path, "rb").read()
    if data[:8] != b"\x89PNG\r\n\x1a\n": raise ValueError("not a PNG")
    at, idat, w = 8, b"", 0
    while at < len(data):
        n, kind = struct.unpack(">I4s", data[at:at + 8])
        body = data[at + 8:at + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if depth != 8 or ctype not in (2, 6) or interlace: raise ValueError("PNG kind")
            bpp = 3 if ctype == 2 else 4
        elif kind == b"IDAT": idat += body
        at += 12 + n
    raw, stride, rows, prev = zlib.decompress(idat), w * bpp, [], bytearray(w * bpp)
    for y in range(h):
        ft, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - bpp] if i >= bpp else 0
            b, c = prev[i], prev[i - bpp] if i >= bpp else 0
            if ft == 1: line[i] = (line[i] + a) & 255
            elif ft == 2: line[i] = (line[i] + b) & 255
            elif ft == 3: line[i] = (line[i] + (a + b) // 2) & 255
            elif ft == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        rows.append(line)
        prev = line
    return w, h, [[tuple(r[x * bpp:x * bpp + 3]) for x in range(w)] for r in rows]

class DevTools:
    """The page's DevTools target, over the WebSocket client above."""
    def __init__(self, profile, url, deadline):
        port = None
        while port is None and time.time() < deadline:
            try: port = int(open(profile + "/DevToolsActivePort").readline())
            except (OSError, ValueError): time.sleep(0.1)
        if port is None: raise RuntimeError("Chromium gave no DevTools port")
        page = None
        while page is None and time.time() < deadline:
            try:
                r, body = get(port, "/json/list")
                page = next((t for t in json.loads(body)
                             if t.get("type") == "page" and t.get("url", "").startswith(url)), None)
            except OSError: pass
            if page is None: time.sleep(0.1)
        if page is None: raise RuntimeError("no page target for " + url)
        path = page["webSocketDebuggerUrl"].split(str(port), 1)[1]
        self.ws, self.id = WS(port, path=path.encode()), 0
        if self.ws.status != 101: raise RuntimeError("DevTools upgrade: %d" % self.ws.status)
        self.ws.s.settimeout(10)
    def call(self, method, **params):
        self.id += 1
        self.ws.send(1, json.dumps({"id": self.id, "method": method, "params": params}).encode())
        while True:
            op, p = self.ws.next(1)
            if op == 8: raise EOFError("DevTools closed")
            m = json.loads(p)
            if m.get("id") == self.id:
                if "error" in m: raise RuntimeError("%s: %s" % (method, m["error"]))
                return m["result"]

IDS = ["up-state", "fps", "source-Alpha", "source-Beta", "ws-state", "frames"]
READ = "JSON.stringify(Object.fromEntries(%s.map(i => [i, (document.getElementById(i) || {}).textContent])))" % json.dumps(IDS)
panel, png = {}, None
deadline = time.time() + 20
try:
    dt = DevTools(sys.argv[1], "http://127.0.0.1:%s/" % sys.argv[2], deadline)
    while time.time() < deadline:
        panel = json.loads(dt.call("Runtime.evaluate", expression=READ, returnByValue=True)["result"]["value"])
        try: shown = int(panel.get("frames") or 0)
        except ValueError: shown = 0
        if shown > 0 and panel.get("up-state") == "receiving" and panel.get("ws-state") == "open":
            break
        time.sleep(0.2)
    # Let the panel's once-a-second figures settle on the stream's rate.
    time.sleep(1.5)
    panel = json.loads(dt.call("Runtime.evaluate", expression=READ, returnByValue=True)["result"]["value"])
    png = base64.b64decode(dt.call("Page.captureScreenshot", format="png")["data"])
    open(sys.argv[3] + "/shot.png", "wb").write(png)
except Exception as e:
    check(False, "Chromium over DevTools: %s: %s" % (type(e).__name__, e))

try:
    w, h, px = png_rgb(sys.argv[3] + "/shot.png")
except Exception as e:
    w, h, px = 0, 0, []
    check(False, "screenshot readable: %s" % e)
if px:
    # The 3D view is the left part (the panel is 300 px wide on the right).
    # The avatars are drawn in the palette's first colours: #ff8c1a, #3db8ff.
    def avatar(c):
        r, g, b = c
        return (r > 200 and 100 < g < 180 and b < 90) or (r < 110 and 150 < g < 215 and b > 210)
    hits = [(x, y) for y in range(h) for x in range(w - 300) if avatar(px[y][x])]
    check(len(hits) > 400, "the skeleton is drawn: %d avatar pixels" % len(hits))
    if hits:
        xs, ys = [x for x, _ in hits], [y for _, y in hits]
        check(max(ys) - min(ys) > 120 and max(xs) - min(xs) > 20,
              "a figure-sized shape: %dx%d px" % (max(xs) - min(xs), max(ys) - min(ys)))
        check(0.1 * w < sum(xs) / len(xs) < 0.7 * w and 0.1 * h < sum(ys) / len(ys) < 0.9 * h,
              "the figure is in the view")
    bg = sum(1 for y in range(0, h, 7) for x in range(0, w - 300, 7) if px[y][x] == (0x12, 0x16, 0x1c))
    check(bg > 0.3 * (h // 7) * ((w - 300) // 7), "mostly background around it (%d)" % bg)
def span(i): return panel.get(i)
check(span("up-state") == "receiving", "panel upstream: %r" % span("up-state"))
r, body = get(int(sys.argv[2]), "/status")
fps = json.loads(body)["upstream"]["fps"]
try: shown = float(span("fps"))
except (TypeError, ValueError): shown = -1
check(abs(shown - fps) <= 0.1 * fps + 2, "panel fps %r near the stream's %r" % (span("fps"), fps))
check(span("source-Alpha") == "live" and span("source-Beta") == "live",
      "panel sources: %r %r" % (span("source-Alpha"), span("source-Beta")))
check(span("ws-state") == "open", "panel viewer link: %r" % span("ws-state"))
try: nframes = int(span("frames"))
except (TypeError, ValueError): nframes = 0
check(nframes > 0, "the page counted frames: %r" % span("frames"))
done()
EOF
    addpy "$tmp/py3.out"
    kill "$chrome_pid"
    wait "$chrome_pid" 2>/dev/null
fi

# ---- 4. the displacement + reference layout (354 + 6 values) -----------------
kill "$play_pid"
wait "$play_pid" 2>/dev/null
"$bin" play --port "$up" --loop --displacement on --reference --format binary "$take" \
    2>"$tmp/play2.err" &
pids+=($!)
python3 - "$http" "$tmp" >"$tmp/py4.out" <<'EOF'
import sys
sys.path.insert(0, sys.argv[2])
from wslib import *
port = int(sys.argv[1])
ws = WS(port)
got, t0 = None, time.time()
ws.s.settimeout(1)
while time.time() - t0 < 10 and got is None:
    try: op, p = ws.next(2)
    except (socket.timeout, EOFError): continue
    f = parse_frame(p)
    if f and f["name"] == "Avatar00": got = f
check(got is not None, "frames after the upstream changed layout")
r, body = get(port, "/status")
vals = [a["values"] for a in json.loads(body)["avatars"] if a["name"] == "Avatar00"]
check(vals == [360], "the upstream sends 354 + 6 values now: %r" % vals)
if got:
    check(got["nj"] == 59, "59 joints")
    # Positions come from the wire now (every bone's, reference floats
    # skipped), so bones keep the file's lengths from frame to frame.
    ys = [q[1] for q in got["pos"]]
    check(100 < max(ys) - min(ys) < 220, "a standing figure (%.1f cm)" % (max(ys) - min(ys)))
    later = None
    while later is None:
        f = parse_frame(ws.next(2)[1])
        if f and f["name"] == "Avatar00" and f["t"] > got["t"] + 0.5: later = f
    a, b = bone_lengths(got), bone_lengths(later)
    check(max(abs(x - y) for x, y in zip(a, b)) < 0.05, "bone lengths fixed with 354 values")
ws.close()
done()
EOF
addpy "$tmp/py4.out"

check "an unmasked frame is one log line" grep -q "ws: .*client frame not masked (1002)" "$tmp/run.err"
check "an oversize message is one log line" grep -q "ws: .*message too big (1009)" "$tmp/run.err"
check "an input flood is one log line" grep -q "ws: .*input over 65536 bytes/s (1008)" "$tmp/run.err"
check "the 17th viewer is logged" grep -q "viewer refused" "$tmp/run.err"
check "no crash, no sanitizer report" bash -c "! grep -qE 'AddressSanitizer|runtime error|Segmentation' '$tmp/run.err' '$tmp/run2.err'"

# A viewer connected when the bridge stops gets close 1001.
python3 - "$http" "$tmp" >"$tmp/py5.out" <<'EOF' &
import sys
sys.path.insert(0, sys.argv[2])
from wslib import *
ws = WS(int(sys.argv[1]))
ws.next(2)
open(sys.argv[2] + "/ws-ready", "w").close()
code, closed = ws.until_close(timeout=10)
check(code == 1001 and closed, "a viewer at shutdown: close %r, closed %r" % (code, closed))
done()
EOF
py5=$!
for _ in $(seq 100); do [ -e "$tmp/ws-ready" ] && break; sleep 0.05; done
for p in "$run_pid" "$run2_pid"; do
    kill -TERM "$p"
    wait "$p"
    check "daemon $p exits 0 on SIGTERM" test $? -eq 0
done
wait "$py5"
addpy "$tmp/py5.out"
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err' '$tmp/run2.err'"

echo "test_viewer: $pass passed, $fail failed"
if [ "$fail" -ne 0 ]; then
    echo "--- daemon log (tail)" >&2
    tail -20 "$tmp/run.err" >&2
fi
[ "$fail" -eq 0 ] || exit 1
if [ "$skipped_browser" -eq 1 ]; then
    echo "SKIP: chromium not found; everything else passed"
    exit 77
fi
exit 0
