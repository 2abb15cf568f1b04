#!/usr/bin/env python3
"""What the shell tests (tests/test_*.sh) and the soak scripts (tests/soak)
do in Python, written once: clients for the daemon's control channel, HTTP
server and WebSocket viewer, readers of its outputs, and the checks of each
shell test, as subcommands.  Standard library only.

    python3 tests/driver.py SUBCOMMAND ARGS...

A subcommand that runs checks prints "PASSES FAILS" on stdout (the shell
test adds them to its own counts: add_counts in tests/lib.sh) and one
"FAIL: what" line on stderr for each failed check; it exits 0 when it could
run at all.  The small ones (free-ports, wait-port, json, ...) say what they
do below.  `python3 tests/driver.py` alone lists them.
"""
import argparse, base64, glob, hashlib, http.client, json, math, os, random, re, socket, struct
import sys, threading, time, zlib
import xml.etree.ElementTree as ET

HOST = "127.0.0.1"
ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))

# ---- checks -----------------------------------------------------------------

passes = fails = 0


def check(cond, what):
    """Counts a pass, or a failure with "FAIL: what" on stderr."""
    global passes, fails
    if cond:
        passes += 1
    else:
        fails += 1
        print("FAIL:", what, file=sys.stderr)


def done():
    """Prints the counts for the shell test to add to its own."""
    print("%d %d" % (passes, fails))


# ---- ports and connections --------------------------------------------------

def free_ports(n):
    """n free loopback ports, held at once so that they differ (closed
    before they are returned)."""
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind((HOST, 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def connect(port, wait=0.0, timeout=5.0, rcvbuf=None):
    """A TCP connection to HOST:port with timeout set, tried again for wait
    seconds while it is refused (the server may be starting)."""
    end = time.time() + wait
    while True:
        s = socket.socket()
        if rcvbuf:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        s.settimeout(timeout)
        try:
            s.connect((HOST, port))
            return s
        except OSError:
            s.close()
            if time.time() >= end:
                raise
            time.sleep(0.05)


def port_open(port):
    """Whether something accepts on HOST:port."""
    s = socket.socket()
    try:
        return s.connect_ex((HOST, port)) == 0
    finally:
        s.close()


def rss_kb(pid):
    """The resident set of a process in kB (VmRSS), or None."""
    try:
        with open("/proc/%d/status" % pid) as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


# ---- the control channel (net/control.c): one JSON object a line ------------

class Conn:
    """A control-channel client that keeps what it read past a line."""

    def __init__(self, port, rcvbuf=None, wait=0.0):
        self.s = connect(port, wait=wait, rcvbuf=rcvbuf)
        self.buf = b""

    def send(self, data):
        self.s.sendall(data)

    def line(self):
        """The next reply line, or None at EOF, reset or timeout."""
        while b"\n" not in self.buf:
            try:
                chunk = self.s.recv(65536)
            except OSError:
                return None
            if not chunk:
                return None
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line

    def req(self, obj):
        """Sends obj (JSON, or bytes as they are) and returns the parsed
        reply: None without one, {"unparsable": line} when it is not JSON."""
        self.send((obj if isinstance(obj, bytes) else json.dumps(obj).encode()) + b"\n")
        line = self.line()
        try:
            return json.loads(line) if line is not None else None
        except ValueError:
            return {"unparsable": line}

    def status(self):
        """The "status" object of a status request."""
        return self.req({"cmd": "status"})["status"]

    def closed(self, timeout=5.0):
        """True when the server closes (FIN or RST) within timeout."""
        self.s.settimeout(timeout)
        try:
            while True:
                chunk = self.s.recv(65536)
                if not chunk:
                    return True
        except (ConnectionResetError, BrokenPipeError):
            return True
        except socket.timeout:
            return False

    def close(self):
        self.s.close()

    def bye(self):
        """Closes gracefully: our FIN, then the server's, which it sends in
        the same loop turn as it frees the connection's slot."""
        try:
            self.s.shutdown(socket.SHUT_WR)
            self.closed(2.0)
        except OSError:
            pass
        self.s.close()


def err_has(reply, needle):
    """Whether reply is an error whose text holds needle."""
    return bool(reply) and reply.get("ok") is False and needle in reply.get("error", "")


def wait_receiving(c, frames=30, timeout=10.0):
    """Polls status on c until the upstream is receiving with more than
    frames frames, at most timeout s; returns the last status."""
    end, st = time.time() + timeout, {}
    while time.time() < end:
        st = c.status()
        if st["upstream"]["state"] == "receiving" and st["upstream"]["frames"] > frames:
            break
        time.sleep(0.1)
    return st


# ---- HTTP (net/http.c) ------------------------------------------------------

def http_get(port, path, method="GET", headers=None, conn=None):
    """One request (on conn when given, else a connection of its own):
    the response and its body."""
    c = conn or http.client.HTTPConnection(HOST, port, timeout=5)
    c.request(method, path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    if not conn:
        c.close()
    return r, body


def http_raw(port, data, timeout=5.0, wait_close=True):
    """Sends bytes, returns everything read until the server closes (or
    the timeout, or with wait_close False the end of a head), and whether
    it closed."""
    s = socket.create_connection((HOST, port), timeout)
    try:
        s.sendall(data)
    except OSError:
        pass
    out, closed = b"", False
    s.settimeout(timeout)
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                closed = True
                break
            out += chunk
            if not wait_close and b"\r\n\r\n" in out:
                break
    except ConnectionResetError:
        closed = True
    except OSError:
        pass
    s.close()
    return out, closed


def status_of(resp):
    """The status code of a raw HTTP/1.1 response, or None."""
    m = re.match(rb"HTTP/1\.1 (\d{3}) ", resp)
    return int(m.group(1)) if m else None


def http_status(port):
    """GET /status parsed, or None when it is not a 200."""
    r, body = http_get(port, "/status")
    return json.loads(body) if r.status == 200 else None


# ---- WebSocket (net/ws.c) and the viewer's frames (net/viewer.h) -------------

GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
rng = random.Random(6455)


class WS:
    """A minimal RFC 6455 client: masked frames out, frames in."""

    def __init__(self, port, extra=b"", rcvbuf=None, answer_pings=True, path=b"/ws"):
        self.s = connect(port, rcvbuf=rcvbuf)
        self.key = base64.b64encode(bytes(rng.randrange(256) for _ in range(16)))
        self.s.sendall(b"GET %s HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nUpgrade: websocket\r\n"
                       b"Connection: Upgrade\r\nSec-WebSocket-Key: %s\r\n"
                       b"Sec-WebSocket-Version: 13\r\n%s\r\n" % (path, port, self.key, extra))
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            d = self.s.recv(4096)
            if not d:
                break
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
            if not d:
                raise EOFError
            self.buf += d

    def frame(self):
        """(fin, opcode, payload) of the next frame; EOFError when closed."""
        self._need(2)
        b0, b1 = self.buf[0], self.buf[1]
        if b1 & 0x80:
            raise ValueError("server frame masked")
        n, at = b1 & 0x7F, 2
        if n == 126:
            self._need(4)
            n, at = struct.unpack(">H", self.buf[2:4])[0], 4
        elif n == 127:
            self._need(10)
            n, at = struct.unpack(">Q", self.buf[2:10])[0], 10
        self._need(at + n)
        p, self.buf = self.buf[at:at + n], self.buf[at + n:]
        return b0 >> 7, b0 & 0x0F, p

    def next(self, want):
        """The next frame of opcode want, answering pings on the way."""
        while True:
            fin, op, p = self.frame()
            if op == 9:
                self.pings += 1
                if self.answer_pings:
                    self.send(10, p)
                if want == 9:
                    return p
                continue
            if op == want or op == 8:
                return op, p

    def send(self, op, payload=b"", mask=True, fin=True):
        n = len(payload)
        h = bytes([(0x80 if fin else 0) | op])
        m = 0x80 if mask else 0
        if n <= 125:
            h += bytes([m | n])
        elif n <= 0xFFFF:
            h += bytes([m | 126]) + struct.pack(">H", n)
        else:
            h += bytes([m | 127]) + struct.pack(">Q", n)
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
        except (EOFError, OSError):
            return code, True
        try:
            while self.s.recv(65536):
                pass
            return code, True
        except socket.timeout:
            return code, False
        except OSError:
            return code, True

    def close(self):
        self.s.close()


def parse_frame(p):
    """A binary viewer frame (net/viewer.h): dict, or None."""
    if len(p) < 13 or p[0] != 1:
        return None
    src, nj = p[1], struct.unpack_from("<H", p, 2)[0]
    t = struct.unpack_from("<d", p, 4)[0]
    nl = p[12]
    name = p[13:13 + nl].decode()
    at = 13 + nl
    if len(p) != at + 14 * nj:
        return None
    par = struct.unpack_from("<%dh" % nj, p, at)
    pos = struct.unpack_from("<%df" % (3 * nj), p, at + 2 * nj)
    return {"source": src, "nj": nj, "t": t, "name": name, "parents": par,
            "pos": [pos[3 * j:3 * j + 3] for j in range(nj)]}


def bone_lengths(f):
    out = []
    for j, p in enumerate(f["parents"]):
        if p < 0:
            continue
        a, b = f["pos"][j], f["pos"][p]
        out.append(sum((a[k] - b[k]) ** 2 for k in range(3)) ** 0.5)
    return out


# ---- binary Axis Neuron frames (src/axis/axis.h) -----------------------------

AXIS_HEADER = 64


def split_frames(buf):
    """The complete binary frames at the start of buf (a 64-byte header
    whose bytes 6..7 give the value count, then 4 bytes per value), and the
    bytes left over."""
    frames = []
    while len(buf) >= AXIS_HEADER:
        size = AXIS_HEADER + 4 * struct.unpack_from("<H", buf, 6)[0]
        if len(buf) < size:
            break
        frames.append(buf[:size])
        buf = buf[size:]
    return frames, buf


def count_frames(port, counter):
    """Connects to port and reads until EOF, adding one to counter[0] per
    complete binary frame."""
    s = socket.create_connection((HOST, port), 5)
    buf = b""
    while True:
        d = s.recv(262144)
        if not d:
            return
        frames, buf = split_frames(buf + d)
        counter[0] += len(frames)


def soak_options(doc):
    """An option parser for a tests/soak script described by doc's first
    line, with --bin (the pnbridge binary: $PNB_BINARY, else build/pnbridge
    in the repository)."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0])
    p.add_argument("--bin",
                   default=os.environ.get("PNB_BINARY", os.path.join(ROOT, "build", "pnbridge")))
    return p


# ---- JSON files -------------------------------------------------------------

def load_json(path):
    """A JSON file, or standard input for "-"."""
    if path == "-":
        return json.load(sys.stdin)
    with open(path) as f:
        return json.load(f)


# ---- test_control.sh ------------------------------------------------------

def fill(port, n, tries=5):
    """n control connections, each served once.  Closes the server has not
    seen yet (a FIN is read a loop turn later) can hold a slot for a
    moment: then everything is closed and tried again."""
    for _ in range(tries):
        conns = [Conn(port) for _ in range(n)]
        if all((k.req({"cmd": "clients"}) or {}).get("ok") for k in conns):
            return conns
        for k in conns:
            k.bye()
        time.sleep(0.2)
    return []


def cmd_control(port, have_up, rec):
    """control PORT HAVE_UP REC: the control channel of a daemon run with
    PNB_CONTROL_IDLE_MS=3000 and --record-dir REC; with HAVE_UP 1 (an
    upstream plays) a recording too, its frame count into REC/frames.txt."""
    port, have_up = int(port), have_up == "1"
    c = Conn(port)
    r = c.req({"cmd": "status"})
    check(r and r.get("ok") is True and isinstance(r.get("status"), dict), "status: %r" % r)
    check(r and "upstream" in r["status"] and "state" in r["status"]["upstream"], "status.upstream")
    check(r and "token" not in json.dumps(r).replace("control_token_set", ""), "status names no token")
    r = c.req({"cmd": "clients", "id": "q1"})
    check(r and r.get("ok") is True and isinstance(r.get("clients"), list), "clients: %r" % r)
    check(r and r.get("id") == "q1", "the id comes back")

    # Bad requests: an error each, and the same connection keeps working.
    for bad, needle in [(b"{not json", "invalid JSON"), (b'{"cmd":"status"', "invalid JSON"),
                        (b"[1,2,3]", "object"), (b'{"nocmd":1}', "cmd"),
                        (b'{"cmd":"frobnicate"}', "unknown command"),
                        (b'{"cmd":"status","bogus":1}', "unknown key")]:
        r = c.req(bad)
        check(err_has(r, needle), "%r -> %r" % (bad, r))
    for cmd in [{"cmd": "cue", "segment": "men-uchi", "avatar": "Avatar00"},
                {"cmd": "arm", "segments": ["men-uchi"]}, {"cmd": "disarm"}]:
        r = c.req(cmd)
        # Without a model the bridge only passes frames through, and says why.
        check(r == {"ok": False, "error": 'splicing is off: model is "none"'},
              "%s -> %r" % (cmd["cmd"], r))
    r = c.req({"cmd": "status"})
    check(r and r["status"]["splice"]["mode"] == "passthrough", "passthrough in /status: %r" % r)
    for path in ["../x.bvh", "a/../../x.bvh", "/tmp/x.bvh", ""]:
        r = c.req({"cmd": "record", "action": "start", "path": path})
        check(r and r.get("ok") is False, "record to %r refused: %r" % (path, r))
    check(not os.path.exists(os.path.join(os.path.dirname(rec), "x.bvh")), "nothing written outside")
    r = c.req({"cmd": "status"})
    check(r and r.get("ok") is True, "still open after the errors")

    # Several lines in one write, a line cut across writes, CRLF, blank lines.
    c.send(b'{"cmd":"status","id":1}\n\n{"cmd":"clients","id":2}\r\n{"cmd":"nope","id":3}\n')
    got = [json.loads(c.line()) for _ in range(3)]
    check([g.get("id") for g in got] == [1, 2, 3], "replies in order: %r" % [g.get("id") for g in got])
    check(got[0]["ok"] and got[1]["ok"] and not got[2]["ok"], "their verdicts")
    c.send(b'{"cmd":"sta')
    time.sleep(0.2)
    c.send(b'tus","id":"cut"}')
    time.sleep(0.2)
    c.send(b"\n")
    r = json.loads(c.line())
    check(r.get("ok") is True and r.get("id") == "cut", "a line cut in three: %r" % r)

    # A line over 64 KiB: an error, then the connection is closed.
    big = Conn(port)
    try: big.send(b"x" * 70000)
    except OSError: pass
    r = big.line()
    check(r is not None and b"longer than 65536" in r, "overlong line reply: %r" % (r[:80] if r else r))
    check(big.closed(), "overlong line closes the connection")
    big.close()
    # Exactly 64 KiB (spaces inside the JSON) is still a request.
    line = b'{"cmd":"status"' + b" " * (65536 - 16) + b"}"
    check(len(line) == 65536, "the line is 64 KiB")
    r = c.req(line)
    check(r and r.get("ok") is True, "a 64 KiB line is answered: %r" % (r and r.get("ok")))

    # Recording, when an upstream plays.
    if have_up:
        st = wait_receiving(c)
        check(st["upstream"]["state"] == "receiving", "upstream receiving: %r" % st["upstream"])
        r = c.req({"cmd": "record", "action": "start", "path": "take1.bvh", "avatar": "Avatar00"})
        check(r == {"ok": True, "path": "take1.bvh"}, "record start: %r" % r)
        r = c.req({"cmd": "record", "action": "start", "path": "take2.bvh"})
        check(err_has(r, "already"), "a second recording refused: %r" % r)
        r = c.req({"cmd": "status"})
        check(r["status"].get("recording") is not None, "status shows the recording")
        time.sleep(1.0)
        r = c.req({"cmd": "record", "action": "stop"})
        check(r and r.get("ok") is True and r.get("frames", 0) > 60, "record stop: %r" % r)
        with open(os.path.join(rec, "frames.txt"), "w") as f: f.write("%d\n" % r.get("frames", -1))
        r = c.req({"cmd": "record", "action": "stop"})
        check(err_has(r, "not recording"), "stop twice: %r" % r)
        r = c.req({"cmd": "record", "action": "start", "path": "take1.bvh"})
        check(r and r.get("ok") is False, "an existing file is not overwritten: %r" % r)
        r = c.req({"cmd": "record", "action": "start", "path": "take1b.bvh", "avatar": "Nobody"})
        check(err_has(r, "Nobody"), "an unknown avatar: %r" % r)
    c.bye()

    # The limit: 16 connections; the 17th gets an error and is closed.
    conns = fill(port, 16)
    check(len(conns) == 16, "16 connections served")
    extra = Conn(port)
    r = extra.line()
    check(r is not None and b"too many" in r, "the 17th is told: %r" % r)
    check(extra.closed(), "the 17th is closed")
    extra.close()
    if conns: conns.pop().bye()
    again = Conn(port)
    r = again.req({"cmd": "clients"})
    check(r and r.get("ok"), "a slot frees when one leaves: %r" % r)
    for k in conns + [again]: k.bye()

    # A client that sends requests but never reads is closed past 1 MiB unsent.
    slow = Conn(port, rcvbuf=4096)
    r = slow.req({"cmd": "clients"})
    check(r and r.get("ok"), "the slow client is served at first: %r" % r)
    # Never read: send until the server's close (a RST, since our requests
    # are left unread) makes a send fail.  Sending is paced so that what was
    # sent is about what the server has answered: each status reply is some
    # 600 bytes, so 1 MiB unsent plus the kernel's buffers (a few MB) is some
    # thousands of requests; 60000 would mean the limit is not in force.
    slow.s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    req = b'{"cmd":"status"}\n' * 100
    sent, died, end = 0, False, time.time() + 30
    while time.time() < end and not died and sent < 60000:
        try:
            slow.send(req)
            sent += 100
            time.sleep(0.002)
        except OSError:
            died = True
    check(died, "a client that does not read is closed (after %d requests)" % sent)
    slow.close()
    probe = Conn(port)
    r = probe.req({"cmd": "clients"})
    check(r and r.get("ok"), "others are still served: %r" % r)

    # Idle: a silent connection closes after PNB_CONTROL_IDLE_MS (3 s here);
    # one that keeps talking stays.
    idle = Conn(port)
    t0 = time.time()
    talk_ok = True
    while time.time() - t0 < 4.0:
        r = probe.req({"cmd": "clients"})
        talk_ok = talk_ok and bool(r and r.get("ok"))
        time.sleep(0.5)
    check(talk_ok, "a talking connection stays past the idle time")
    check(idle.closed(3.0), "an idle connection is closed")
    check(time.time() - t0 >= 2.5, "not before the idle time (%.1f s)" % (time.time() - t0))
    probe.close()
    done()


def cmd_control_token(port, token):
    """control-token PORT TOKEN: the token of a daemon run with
    --control-token TOKEN and a corrupt --model bad.pnm."""
    port = int(port)
    c = Conn(port)
    r = c.req({"cmd": "status"})
    check(err_has(r, "authentication required"), "status before auth: %r" % r)
    check(c.closed(), "closed after a request before auth")
    c = Conn(port)
    r = c.req(b"garbage")
    check(err_has(r, "authentication required"), "garbage first: %r" % r)
    check(c.closed(), "closed after garbage first")
    for wrong in [token[:-1], token + "x", token[:-1] + "X", "", "nope"]:
        c = Conn(port)
        c.send(b"\n")  # a blank line is not a first request
        line = None
        c.send(('{"cmd":"auth","token":%s}\n' % json.dumps(wrong)).encode())
        line = c.line()
        check(line is not None and b"authentication failed" in line, "wrong token %r: %r" % (wrong, line))
        check(line is None or token.encode() not in line, "the reply holds no token")
        check(line is None or wrong == "" or wrong.encode() not in line, "nor the wrong one")
        check(c.closed(), "a wrong token closes")
    c = Conn(port)
    r = c.req({"cmd": "auth", "token": token})
    check(r == {"ok": True}, "the right token: %r" % r)
    r = c.req({"cmd": "status"})
    check(r and r.get("ok") is True, "status after auth: %r" % (r and r.get("ok")))
    check(token not in json.dumps(r), "status holds no token")
    sp = r["status"]["splice"] if r and r.get("ok") else {}
    check(sp.get("mode") == "passthrough" and "bad.pnm" in (sp.get("reason") or ""),
          "a corrupt model gives passthrough with the reason: %r" % sp)
    r = c.req(b"{bad")
    check(err_has(r, "invalid JSON"), "after auth, bad JSON is an error: %r" % r)
    r = c.req({"cmd": "clients"})
    check(r and r.get("ok") is True, "and the connection stays")
    c.close()
    done()


# ---- test_http.sh ---------------------------------------------------------

def cmd_http(port, token):
    """http PORT TOKEN: the HTTP server of a daemon run with
    PNB_HTTP_HEAD_TIMEOUT_MS=1500, --control-token TOKEN and no upstream."""
    port, token = int(port), token.encode()

    wait_port(port)

    # /status: JSON with the upstream state.
    r, body = http_get(port, "/status")
    check(r.status == 200, "/status 200 (%d)" % r.status)
    check(r.getheader("Content-Type", "").startswith("application/json"), "/status is JSON")
    check(int(r.getheader("Content-Length", "-1")) == len(body), "/status Content-Length")
    try: st = json.loads(body)
    except ValueError: st = None
    check(isinstance(st, dict), "/status parses")
    check(st and st.get("upstream", {}).get("state") in ("disconnected", "connecting"),
          "/status upstream state: %r" % (st and st.get("upstream")))
    check(token not in body, "/status holds no token")
    check(st and st.get("config", {}).get("control_token_set") is True, "only that one is set")
    r, body = http_get(port, "/status?pretty=1&x")
    check(r.status == 200 and json.loads(body), "/status with a query")

    # /metrics: every line a comment or "name{labels} value".
    r, body = http_get(port, "/metrics")
    check(r.status == 200, "/metrics 200")
    check(r.getheader("Content-Type", "").startswith("text/plain; version=0.0.4"),
          "/metrics content type: %r" % r.getheader("Content-Type"))
    sample = re.compile(r'^[a-zA-Z_:][a-zA-Z0-9_:]*(\{[a-zA-Z_][a-zA-Z0-9_]*="[^"]*"'
                        r'(,[a-zA-Z_][a-zA-Z0-9_]*="[^"]*")*\})? [-+]?([0-9.eE+-]+|Inf|NaN)$')
    lines = body.decode().splitlines()
    bad = [l for l in lines if l and not l.startswith("#") and not sample.match(l)]
    check(lines and not bad, "/metrics lines parse; bad: %r" % bad[:3])
    values = {}
    for l in lines:
        if l and not l.startswith("#"):
            name, val = l.rsplit(" ", 1)
            values[name] = float(val)
    check("pnb_frames_in_total" in values, "/metrics has pnb_frames_in_total")
    types = [l for l in lines if l.startswith("# TYPE ")]
    check(all(l.split()[3] in ("counter", "gauge", "histogram", "summary", "untyped") for l in types)
          and types, "/metrics TYPE lines")

    r, body = http_get(port, "/healthz")
    check(r.status == 200 and body == b"ok\n", "/healthz: %d %r" % (r.status, body))
    r, body = http_get(port, "/")
    check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/html"), "/ is HTML")
    check(b"pnbridge" in body and b'href="/status"' in body and b'href="/metrics"' in body,
          "/ names pnbridge and links /status and /metrics")
    for path in ["/nope", "/status/", "/STATUS", "/metrics.txt"]:
        r, body = http_get(port, path)
        check(r.status == 404, "%s 404 (%d)" % (path, r.status))

    # Methods: 405 with Allow; HEAD is the head of GET.
    for m in ["POST", "PUT", "DELETE", "OPTIONS", "PATCH"]:
        r, body = http_get(port, "/status", method=m)
        check(r.status == 405, "%s 405 (%d)" % (m, r.status))
        check("GET" in (r.getheader("Allow") or ""), "%s Allow: %r" % (m, r.getheader("Allow")))
    r, body = http_get(port, "/healthz", method="HEAD")
    check(r.status == 200 and body == b"" and r.getheader("Content-Length") == "3", "HEAD /healthz")

    # Malformed heads: 400 and a close; another version 505; too big 431.
    for req, want in [(b"GARBAGE\r\n\r\n", 400), (b"GET /\r\n\r\n", 400),
                      (b"GET / HTTP/1.1\r\n\r\n", 400),             # no Host
                      (b"GET  / HTTP/1.1\r\nHost: a\r\n\r\n", 400),
                      (b"GET / HTTP/1.1\r\nHost: a\r\nBad Header: 1\r\n\r\n", 400),
                      (b"GET / HTTP/1.1\r\nHost: a\r\n folded\r\n\r\n", 400),
                      (b"GET /\x01 HTTP/1.1\r\nHost: a\r\n\r\n", 400),
                      (b"\x16\x03\x01\x00\xa5\x01\x00\x00\xa1\x03\x03", 400),  # TLS
                      (b"GET / HTTP/2.0\r\nHost: a\r\n\r\n", 505),
                      (b"GET / HTTP/1.1\r\nHost: a\r\nX-Big: " + b"b" * 5000 + b"\r\n\r\n", 431),
                      (b"GET / HTTP/1.1\r\nHost: a\r\n" + b"X-Filler: " + b"f" * 300 + b"\r\n" * 1
                       + (b"X-More: " + b"m" * 300 + b"\r\n") * 40 + b"\r\n", 431),
                      (b"GET /" + b"u" * 9000 + b" HTTP/1.1\r\nHost: a\r\n\r\n", 414)]:
        out, closed = http_raw(port, req)
        check(status_of(out) == want, "%r...: %r, wanted %d" % (req[:24], out[:40], want))
        check(closed, "%r... closed" % req[:24])
        check(b"Connection: close" in out, "%r... says Connection: close" % req[:24])
    # A bare-LF request is fine.
    out, closed = http_raw(port, b"GET /healthz HTTP/1.0\n\n")
    check(status_of(out) == 200 and out.endswith(b"\r\n\r\nok\n") and closed, "bare LF, HTTP/1.0")

    # Keep-alive: several requests on one connection, and pipelined ones.
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    codes = [http_get(port, p, conn=c)[0].status for p in ["/healthz", "/status", "/nope", "/metrics"]]
    check(codes == [200, 200, 404, 200], "keep-alive: %r" % codes)
    c.close()
    out, closed = http_raw(port, b"GET /healthz HTTP/1.1\r\nHost: a\r\n\r\nGET /nope HTTP/1.1\r\nHost: a\r\n\r\n"
                      b"GET /healthz HTTP/1.1\r\nHost: a\r\nConnection: close\r\n\r\n")
    check([int(x) for x in re.findall(rb"HTTP/1\.1 (\d{3}) ", out)] == [200, 404, 200],
          "pipelined: %r" % re.findall(rb"HTTP/1\.1 (\d{3}) ", out))
    check(closed and out.endswith(b"ok\n"), "Connection: close closes after the response")

    # Slowloris: a head not complete in time gets 408 and a close; a silent
    # connection is closed.  The timeout is 1.5 s here.
    t0 = time.time()
    out, closed = http_raw(port, b"GET /status HTTP/1.1\r\nHost: a\r\nX-Slow: 1", timeout=6)
    dt = time.time() - t0
    check(status_of(out) == 408 and closed, "a stalled head gets 408: %r" % out[:40])
    check(1.2 <= dt <= 5, "after the head timeout (%.2f s)" % dt)
    t0 = time.time()
    out, closed = http_raw(port, b"", timeout=6)
    dt = time.time() - t0
    check(out == b"" and closed and dt <= 5, "a silent connection is closed (%.2f s)" % dt)
    # Trickling one byte at a time does not restart the clock.
    s = socket.create_connection(("127.0.0.1", port), 5)
    t0, got = time.time(), b""
    try:
        for ch in b"GET /status HTTP/1.1\r\nHost: aaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaaa":
            s.send(bytes([ch]))
            time.sleep(0.1)
            if time.time() - t0 > 6: break
    except OSError: pass
    s.settimeout(3)
    try: got = s.recv(4096)
    except OSError: pass
    s.close()
    check(status_of(got) == 408 and time.time() - t0 < 6, "a trickled head times out: %r" % got[:40])
    # A console POST whose body trickles in is under the same clock: the
    # head is whole at once, the body never is, and the slot is freed.
    s = socket.create_connection(("127.0.0.1", port), 5)
    t0, got = time.time(), b""
    try:
        s.sendall(b"POST /api/status HTTP/1.1\r\nHost: a\r\nContent-Type: application/json\r\n"
                  b"Content-Length: 200\r\n\r\n{")
        s.settimeout(0.1)
        while time.time() - t0 < 6 and not got:
            s.send(b" ")
            try: got = s.recv(4096)
            except socket.timeout: pass
    except OSError: pass
    s.close()
    dt = time.time() - t0
    check(status_of(got) == 408 and dt < 5, "a trickled body times out (%.2f s): %r" % (dt, got[:40]))

    # Idle connections (no request yet) never keep a request out: 64 of
    # them, then one that asks at once is served.
    idle = [socket.create_connection(("127.0.0.1", port), 5) for _ in range(64)]
    time.sleep(0.2)
    out, closed = http_raw(port, b"GET /healthz HTTP/1.1\r\nHost: a\r\n\r\n", timeout=3)
    check(status_of(out) == 200, "a request among 64 idle connections is served: %r" % out[:40])
    for s in idle: s.close()
    # The cap per address (http_max_per_ip, 32 by default): 32 served
    # keep-alive connections; the 33rd gets 503.  The head timeout (1.5 s)
    # is long enough to hold the 32 open.  (The cap of 64 in all is
    # tests/test_conn.c's.)
    conns = []
    for _ in range(32):
        s = socket.create_connection(("127.0.0.1", port), 5)
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: a\r\n\r\n")
        conns.append(s)
    for s in conns:
        got = b""
        while b"ok\n" not in got:
            d = s.recv(4096)
            if not d: break
            got += d
    out, closed = http_raw(port, b"GET /healthz HTTP/1.1\r\nHost: a\r\n\r\n", timeout=3)
    check(status_of(out) == 503 and closed, "the 33rd from one address gets 503: %r" % out[:40])
    for s in conns: s.close()
    time.sleep(0.5)
    r, body = http_get(port, "/healthz")
    check(r.status == 200, "served again once they are gone (%d)" % r.status)
    done()


# ---- test_viewer.sh -------------------------------------------------------

def cmd_viewer(port):
    """viewer PORT: the page, bad upgrades, a real client, limits and slow
    readers, on a daemon whose upstream plays avatars Alpha and Beta."""
    port = int(port)

    # The page and its files, embedded in the binary.
    r, body = http_get(port, "/")
    check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/html"), "/ is HTML")
    for needle in [b'id="view"', b'id="up-state"', b'id="fps"', b'id="clients"', b'id="avatars"',
                   b'id="timeline"', b'src="/viewer.js"', b'href="/viewer.css"', b'href="/status"']:
        check(needle in body, "/ holds %r" % needle)
    check(b"http://" not in body.replace(b'href="http', b"") and b"cdn" not in body.lower(),
          "/ loads nothing from elsewhere")
    r2, body2 = http_get(port, "/index.html")
    check(r2.status == 200 and body2 == body, "/index.html is /")
    r, js = http_get(port, "/viewer.js")
    check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/javascript"),
          "/viewer.js: %d %r" % (r.status, r.getheader("Content-Type")))
    check(int(r.getheader("Content-Length", "-1")) == len(js) and b"WebSocket" in js, "/viewer.js body")
    r, css = http_get(port, "/viewer.css")
    check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/css"), "/viewer.css")
    r, b = http_get(port, "/viewer.js", method="HEAD")
    check(r.status == 200 and b == b"" and int(r.getheader("Content-Length")) == len(js), "HEAD /viewer.js")
    for path in ["/nope", "/ws/", "/viewer.jsx", "/www/viewer.js", "/../viewer.js"]:
        r, b = http_get(port, path)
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
        out, _ = http_raw(port, req)
        check(out.startswith(b"HTTP/1.1 400 "), "bad upgrade -> 400: %r" % out[:40])
        check(reason in out.split(b"\r\n\r\n", 1)[-1], "400 says why (%r): %r" % (reason, out[-80:]))
    out, _ = http_raw(port, base + b"Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 9\r\n"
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
    r, body = http_get(port, "/healthz")
    check(r.status == 200, "still healthy (%d)" % r.status)
    ws = WS(port)
    op, p = ws.next(2)
    check(op == 2 and parse_frame(p) is not None, "and still streams frames")
    ws.close()
    done()


def cmd_viewer_ping(port):
    """viewer-ping PORT: a viewer that never answers pings is closed, one
    that does stays (a daemon with PNB_WS_PING_MS=300)."""
    port = int(port)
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
                r, body = http_get(port, "/json/list")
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


def cmd_viewer_browser(profile, port, outdir):
    """viewer-browser PROFILE PORT OUTDIR: a headless Chromium with user data
    PROFILE showing http://127.0.0.1:PORT/ drew the skeleton (a screenshot
    into OUTDIR/shot.png) and filled the panel."""
    IDS = ["up-state", "fps", "source-Alpha", "source-Beta", "ws-state", "frames"]
    READ = "JSON.stringify(Object.fromEntries(%s.map(i => [i, (document.getElementById(i) || {}).textContent])))" % json.dumps(IDS)
    panel, png = {}, None
    deadline = time.time() + 20
    try:
        dt = DevTools(profile, "http://127.0.0.1:%s/" % port, deadline)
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
        open(outdir + "/shot.png", "wb").write(png)
    except Exception as e:
        check(False, "Chromium over DevTools: %s: %s" % (type(e).__name__, e))

    try:
        w, h, px = png_rgb(outdir + "/shot.png")
    except Exception as e:
        w, h, px = 0, 0, []
        check(False, "screenshot readable: %s" % e)
    if px:
        # The 3D view is the left part (the panel is 360 px wide on the right).
        # The avatars are drawn in the palette's first colours: #ff8c1a, #3db8ff.
        def avatar(c):
            r, g, b = c
            return (r > 200 and 100 < g < 180 and b < 90) or (r < 110 and 150 < g < 215 and b > 210)
        hits = [(x, y) for y in range(h) for x in range(w - 360) if avatar(px[y][x])]
        check(len(hits) > 400, "the skeleton is drawn: %d avatar pixels" % len(hits))
        if hits:
            xs, ys = [x for x, _ in hits], [y for _, y in hits]
            check(max(ys) - min(ys) > 120 and max(xs) - min(xs) > 20,
                  "a figure-sized shape: %dx%d px" % (max(xs) - min(xs), max(ys) - min(ys)))
            check(0.1 * w < sum(xs) / len(xs) < 0.7 * w and 0.1 * h < sum(ys) / len(ys) < 0.9 * h,
                  "the figure is in the view")
        bg = sum(1 for y in range(0, h, 7) for x in range(0, w - 360, 7) if px[y][x] == (0x12, 0x16, 0x1c))
        check(bg > 0.3 * (h // 7) * ((w - 360) // 7), "mostly background around it (%d)" % bg)
    def span(i): return panel.get(i)
    check(span("up-state") == "receiving", "panel upstream: %r" % span("up-state"))
    r, body = http_get(int(port), "/status")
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


def cmd_viewer_layout(port):
    """viewer-layout PORT: frames with 59 joints and fixed bones once the
    upstream sends the displacement and reference layout (354 + 6 values)."""
    port = int(port)
    ws = WS(port)
    got, t0 = None, time.time()
    ws.s.settimeout(1)
    while time.time() - t0 < 10 and got is None:
        try: op, p = ws.next(2)
        except (socket.timeout, EOFError): continue
        f = parse_frame(p)
        if f and f["name"] == "Avatar00": got = f
    check(got is not None, "frames after the upstream changed layout")
    r, body = http_get(port, "/status")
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


def cmd_viewer_shutdown(port, ready):
    """viewer-shutdown PORT READY: a viewer that touches the file READY once
    it has a frame, then gets close 1001 when the daemon stops."""
    ws = WS(int(port))
    ws.next(2)
    open(ready, "w").close()
    code, closed = ws.until_close(timeout=10)
    check(code == 1001 and closed, "a viewer at shutdown: close %r, closed %r" % (code, closed))
    done()


# ---- test_bridge_diskfull.sh ----------------------------------------------

class TextReader(threading.Thread):
    """A downstream text client, connected at once and read all along (it
    starts itself): frames end with "||"; the arrival time of each is
    kept."""

    def __init__(self, port):
        super().__init__(daemon=True)
        self.s = connect(port, wait=10.0)
        self.s.settimeout(None)
        self.times, self.eof = [], False
        self.start()

    def run(self):
        self.tail = b""
        while True:
            try:
                chunk = self.s.recv(65536)
            except OSError:
                chunk = b""
            if not chunk:
                self.eof = True
                return
            self.take_bytes(chunk)

    def take_bytes(self, chunk):
        """Counts the frames that end in chunk (a subclass may read them)."""
        n = (self.tail + chunk).count(b"||")
        self.tail = (self.tail + chunk)[-1:]
        now = time.time()
        self.times.extend([now] * n)

    def since(self, t):
        return sum(1 for x in self.times if x >= t)


def cmd_diskfull(down, ctl, http_port, mnt, log):
    """diskfull DOWN CTL HTTP MNT LOG: a recording to the full tmpfs MNT ends
    and the relay goes on; the frames the error line in LOG gives go to
    MNT/../frames.txt."""
    down, ctl, http_port = int(down), int(ctl), int(http_port)
    # A downstream client, connected before everything and read all along.
    rd = TextReader(down)
    c = Conn(ctl, wait=10.0)
    st = wait_receiving(c)
    check(st.get("upstream", {}).get("state") == "receiving",
          "upstream receiving: %r" % st.get("upstream"))

    r = c.req({"cmd": "record", "action": "start", "path": "take.bvh"})
    check(r == {"ok": True, "path": "take.bvh"}, "record start: %r" % r)
    t_start = time.time()
    # 512 KiB at ~650 bytes a frame and 120 fps: full after some 7 s.
    stopped = None
    while time.time() - t_start < 40:
        st = c.req({"cmd": "status"})["status"]
        if st.get("recording") is None:
            stopped = time.time()
            break
        time.sleep(0.1)
    check(stopped is not None,
          "the recording ends when the disk is full (status %r)" % st.get("recording"))
    stopped = stopped or time.time()
    vfs = os.statvfs(mnt)
    free = vfs.f_bavail * vfs.f_frsize
    check(free < 4096, "the disk is full (%d bytes free)" % free)

    # The relay goes on: the reader keeps its connection and its rate.
    time.sleep(2.2)
    n_after = rd.since(stopped + 0.2)
    check(not rd.eof, "the downstream client is still connected")
    check(n_after >= 200, "frames after the disk filled: %d in 2 s (120 fps)" % n_after)
    during = rd.since(t_start) - n_after
    check(during >= 600, "frames while recording: %d" % during)

    hs = http_status(http_port)
    check(hs is not None and "recording" in hs and hs["recording"] is None,
          "/status shows no recording: %r" % (hs and hs.get("recording")))
    check(hs is not None and hs["upstream"]["state"] == "receiving",
          "/status: upstream still receiving")
    r = c.req({"cmd": "record", "action": "stop"})
    check(r and r.get("ok") is False and "not recording" in r.get("error", ""),
          "stop after it ended: %r" % r)

    # On the full disk a new recording is refused with the reason, leaving nothing.
    r = c.req({"cmd": "record", "action": "start", "path": "take2.bvh"})
    check(r and r.get("ok") is False and "No space left" in r.get("error", ""),
          "start on a full disk: %r" % r)
    check(not os.path.exists(os.path.join(mnt, "take2.bvh")), "no take2.bvh left behind")
    check(not os.path.exists(os.path.join(mnt, "take2.json")), "no take2.json left behind")

    # The error line: exactly one, naming the file and the frames it holds.
    with open(log) as f: lines = f.read().splitlines()
    errs = [l for l in lines if " error " in l and "take.bvh" in l]
    check(len(errs) == 1, "one error line for the full disk, not %d: %r" % (len(errs), errs))
    m = re.search(r"No space left on device after (\d+) frames", errs[0]) if errs else None
    check(m is not None, "the error line names ENOSPC and the frames kept: %r" % errs[:1])
    with open(os.path.join(os.path.dirname(mnt), "frames.txt"), "w") as f:
        f.write("%s\n" % (m.group(1) if m else "-1"))
    c.s.close()
    done()


# ---- test_bridge_hostile.sh -----------------------------------------------

def short_take(c, path, seconds=0.5, frames=30):
    """Records path over the control connection c for seconds; returns
    whether start and stop succeeded with more than frames frames, and
    their replies."""
    a = c.req({"cmd": "record", "action": "start", "path": path})
    time.sleep(seconds)
    b = c.req({"cmd": "record", "action": "stop"})
    ok = bool(a and a.get("ok") and b and b.get("ok") and b.get("frames", 0) > frames)
    return ok, (a, b)


def alive(pid):
    """Whether process pid exists (and is not a zombie)."""
    try:
        with open("/proc/%d/stat" % pid) as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def sidecar(path):
    """The parsed sidecar at path, or {}."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def cmd_signals(down, ctl, pid, rec, log):
    """signals DOWN CTL PID REC LOG: SIGHUP, SIGUSR1 and SIGUSR2 to the daemon
    PID leave it running, its client receiving and its recording going; the
    take in REC finishes with its frames; LOG has a line for each."""
    import signal
    pid = int(pid)
    rd = TextReader(int(down))
    c = Conn(int(ctl), wait=10.0)
    st = wait_receiving(c)
    check(st.get("upstream", {}).get("state") == "receiving", "upstream receiving")
    r = c.req({"cmd": "record", "action": "start", "path": "sig.bvh"})
    check(r and r.get("ok"), "record start: %r" % r)
    for sig in (signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2):
        os.kill(pid, sig)
        t = time.time()
        time.sleep(1.0)
        name = signal.Signals(sig).name
        check(alive(pid), "alive after %s" % name)
        n = rd.since(t + 0.2)
        check(not rd.eof and n >= 60, "%s: the client got %d frames in 0.8 s (120 fps)" % (name, n))
        st = c.req({"cmd": "status"})
        rec_st = st and st.get("status", {}).get("recording")
        check(rec_st is not None and rec_st.get("path", "").endswith("sig.bvh"),
              "%s: still recording: %r" % (name, rec_st))
    r = c.req({"cmd": "record", "action": "stop"})
    frames = r.get("frames", 0) if r else 0
    check(r and r.get("ok") and frames > 300, "record stop after the signals: %r" % r)
    # The writer thread finishes the file after the reply: its final
    # sidecar follows within moments.
    side, until = {}, time.time() + 3.0
    while side.get("complete") is not True and time.time() < until:
        time.sleep(0.02)
        side = sidecar(os.path.join(rec, "sig.json"))
    check(side.get("complete") is True and side.get("frames") == frames,
          "sidecar complete with the %d frames: %r" % (frames, {k: side.get(k) for k in ("complete", "frames")}))
    with open(log) as f:
        text = f.read()
    check("SIGHUP" in text, "a log line for SIGHUP")
    m = re.search(r"status: upstream \S+ (\w+), ([\d.]+) fps, \d+ frames in, (\d+) clients, "
                  r"recording \S+sig\.bvh \((\d+) frames\)", text)
    check(m is not None and m.group(1) == "receiving" and float(m.group(2)) > 100
          and int(m.group(3)) >= 1, "the SIGUSR1 status line: %r" % (m and m.group(0)))
    check("signal %d ignored" % signal.SIGUSR2 in text, "a log line for SIGUSR2")
    c.close()
    done()


def cmd_filesize(down, ctl, pid, rec, log):
    """filesize DOWN CTL PID REC LOG: a recording that meets the daemon's
    file-size limit (ulimit -f) ends with an error, honest in its sidecar;
    the daemon, its client and the next recording go on."""
    pid = int(pid)
    rd = TextReader(int(down))
    c = Conn(int(ctl), wait=10.0)
    wait_receiving(c)
    r = c.req({"cmd": "record", "action": "start", "path": "big.bvh"})
    check(r and r.get("ok"), "record start: %r" % r)
    t0, ended = time.time(), None
    while time.time() - t0 < 30:
        st = c.req({"cmd": "status"})
        if st is None or st["status"].get("recording") is None:
            ended = time.time()
            break
        time.sleep(0.1)
    check(ended is not None and st is not None, "the recording ends at the limit")
    time.sleep(1.2)
    check(alive(pid), "the daemon is alive after the limit")
    n = rd.since((ended or time.time()) + 0.2)
    check(not rd.eof and n >= 100, "the client got %d frames in the second after (120 fps)" % n)
    side = sidecar(os.path.join(rec, "big.json"))
    err = side.get("error", "")
    check("File too large" in err and side.get("complete") is False and "ended_wall" in side,
          "the sidecar says it ended and why: %r" % {k: side.get(k) for k in ("complete", "error", "ended_wall")})
    with open(log) as f:
        lines = [l for l in f.read().splitlines() if " error " in l and "big.bvh" in l]
    check(len(lines) == 1 and "File too large" in lines[0], "one error line: %r" % lines)
    m = re.search(r"after (\d+) frames", err)
    check(m is not None and side.get("frames") == int(m.group(1)) > 0,
          "the sidecar's frames are the error's: %r" % side.get("frames"))
    os.unlink(os.path.join(rec, "big.bvh"))
    ok, replies = short_take(c, "small.bvh")
    check(ok, "a recording after it works: %r" % (replies,))
    c.close()
    done()


def cmd_recdir(down, ctl, rec, outside):
    """recdir DOWN CTL REC OUTSIDE: names planted in the record folder REC (a
    link to the folder OUTSIDE, links to files in it, a FIFO) are refused
    over the control channel, nothing outside is written, and the FIFO
    stalls neither the stream nor the control channel."""
    rd = TextReader(int(down))
    c = Conn(int(ctl), wait=10.0)
    wait_receiving(c)
    c.s.settimeout(3.0)
    before = {n: open(os.path.join(outside, n), "rb").read() for n in os.listdir(outside)}
    cases = [("linkdir/evil.bvh", False, "a linked folder"),
             ("x.bvh", False, "x.json.tmp linked out"),
             ("link.bvh", True, "a linked .bvh with force")]
    for path, force, what in cases:
        r = c.req({"cmd": "record", "action": "start", "path": path, "force": force})
        check(r and r.get("ok") is False and "symbolic link" in r.get("error", ""),
              "%s refused: %r" % (what, r))
        if r and r.get("ok"):
            c.req({"cmd": "record", "action": "stop"})
    after = {n: open(os.path.join(outside, n), "rb").read() for n in os.listdir(outside)}
    check(after == before, "nothing written outside: %r" % sorted(set(after) ^ set(before)))
    check(not os.path.lexists(os.path.join(rec, "x.bvh")), "no x.bvh left")

    # A FIFO under the sidecar's temporary name: refused at once, the
    # client's rate kept.
    t = time.time()
    r = c.req({"cmd": "record", "action": "start", "path": "f.bvh"})
    dt = time.time() - t
    check(r and r.get("ok") is False and "not a regular file" in r.get("error", ""),
          "the FIFO refused: %r" % r)
    check(dt < 1.0, "refused in %.3f s" % dt)
    time.sleep(1.2)
    n = rd.since(t + 0.2)
    check(not rd.eof and n >= 100, "the client got %d frames in the second after (120 fps)" % n)
    # On code that blocks on the FIFO, a reader lets its open go on, so the
    # daemon can still be stopped.
    try:
        os.close(os.open(os.path.join(rec, "f.json.tmp"), os.O_RDONLY | os.O_NONBLOCK))
    except OSError:
        pass
    c.s.settimeout(5.0)
    ok, replies = short_take(c, "ok.bvh")
    check(ok, "a plain take still works: %r" % (replies,))
    c.close()
    done()


# ---- test_bridge_admission.sh: lock-outs, guessing, slowloris, descriptors ---

class TakeChecker(TextReader):
    """A downstream text client that checks every frame against the take
    `pnbridge play --loop` sends (the BVH file's frames, in order, over and
    over): each frame must be the take's next one.  It starts itself."""

    def __init__(self, port, bvh):
        with open(bvh) as f:
            lines = f.read().split("MOTION", 1)[1].strip().split("\n")[2:]
        self.take = [tuple(round(float(v), 2) for v in ln.split()) for ln in lines if ln.strip()]
        self.frames = self.lost = self.invented = 0
        self.at = None            # the take's index of the last frame read
        self.buf = b""
        super().__init__(port)

    def locate(self, vals):
        return [i for i, t in enumerate(self.take) if t == vals]

    def frame(self, text):
        parts = text.split()
        try:
            vals = tuple(round(float(v), 2) for v in parts[2:])
        except ValueError:
            self.invented += 1
            return
        self.frames += 1
        self.times.append(time.time())
        n = len(self.take)
        if self.at is not None and self.take[(self.at + 1) % n] == vals:
            self.at = (self.at + 1) % n
            return
        where = self.locate(vals)
        if not where:
            self.invented += 1
            return
        if self.at is not None:
            # Frames skipped from the expected one to where this one is.
            self.lost += min((w - self.at - 1) % n for w in where)
        self.at = where[0]

    def take_bytes(self, chunk):
        self.buf += chunk
        while b"||" in self.buf:
            one, self.buf = self.buf.split(b"||", 1)
            self.frame(one.decode(errors="replace"))

    def report(self, what, since=None):
        """Checks that nothing was lost or invented (and, with since, that
        frames kept coming at 120 fps from then)."""
        check(not self.eof, "%s: the client is still connected" % what)
        check(self.lost == 0 and self.invented == 0,
              "%s: %d frames, %d lost, %d not in the take" % (what, self.frames, self.lost,
                                                              self.invented))
        if since is not None:
            span = time.time() - since
            n = sum(1 for t in self.times if t >= since)
            check(n >= 0.9 * 120 * span, "%s: %d frames in %.1f s (120 fps)" % (what, n, span))
            gaps = [b - a for a, b in zip(self.times, self.times[1:]) if a >= since]
            worst = max(gaps) if gaps else 0
            print("MEASURE: %s: %d frames in %.1f s, worst gap %.1f ms" % (what, n, span,
                                                                        worst * 1e3),
                  file=sys.stderr)


def connect_from(src, port, timeout=5.0):
    """A TCP connection to HOST:port from the loopback address src."""
    s = socket.socket()
    s.settimeout(timeout)
    s.bind((src, 0))
    s.connect((HOST, port))
    return s


class Holders(threading.Thread):
    """n connections from src to port, kept open: idle (send nothing), or
    dripping (one byte of data every drip seconds).  One the server closes
    is opened again after `again` seconds, as a patient attacker would (a
    flood of connections is another attack).  stop() ends them."""

    def __init__(self, src, port, n, data=b"", drip=0.0, again=0.5):
        super().__init__(daemon=True)
        self.src, self.port, self.n, self.data, self.drip = src, port, n, data, drip
        self.again = again
        self.gone = [0.0] * n
        self.socks = [None] * n
        self.pos = [0] * n
        self.reopened = 0
        self.running = True
        self.start()

    def run(self):
        next_drip = time.time()
        while self.running:
            for i in range(self.n):
                s = self.socks[i]
                if s is not None:
                    try:
                        s.setblocking(False)
                        if s.recv(4096) == b"":
                            raise OSError("closed")
                    except BlockingIOError:
                        pass
                    except OSError:
                        s.close()
                        s = self.socks[i] = None
                        self.gone[i] = time.time()
                if s is None and time.time() - self.gone[i] >= self.again:
                    try:
                        self.socks[i] = connect_from(self.src, self.port, 2.0)
                        self.pos[i] = 0
                        self.reopened += 1
                    except OSError:
                        self.gone[i] = time.time()
            if self.drip and time.time() >= next_drip:
                next_drip = time.time() + self.drip
                for i, s in enumerate(self.socks):
                    if s is None or not self.data:
                        continue
                    try:
                        s.send(self.data[self.pos[i] % len(self.data):][:1])
                        self.pos[i] += 1
                    except OSError:
                        pass
            time.sleep(0.02)

    def stop(self):
        self.running = False
        self.join(3.0)
        for s in self.socks:
            if s is not None:
                s.close()


def operator_auth(src, port, token):
    """Connects from src, authenticates and asks for the status; returns
    the seconds from before the connect to the status reply, or None."""
    t0 = time.time()
    try:
        s = connect_from(src, port, 3.0)
    except OSError:
        return None
    c = Conn.__new__(Conn)
    c.s, c.buf = s, b""
    try:
        r = c.req({"cmd": "auth", "token": token})
        if not (r and r.get("ok")):
            return None
        r = c.req({"cmd": "status"})
        return time.time() - t0 if r and r.get("ok") else None
    finally:
        s.close()


def lockout(ctl, token, rd):
    """Idle and slow-drip control connections, from the operator's address
    and another: the operator still gets in within a second, every time."""
    t_start = time.time()
    drip_line = b'{"cmd":"auth","token":"' + b"x" * 200
    # From the operator's address as many as its cap allows, from another
    # more than that.
    attackers = [Holders("127.0.0.1", ctl, 10), Holders("127.0.0.2", ctl, 30),
                 Holders("127.0.0.1", ctl, 6, drip_line, 0.5),
                 Holders("127.0.0.2", ctl, 14, drip_line, 0.5)]
    time.sleep(1.5)
    times = []
    for i in range(10):
        times.append(operator_auth("127.0.0.1" if i % 2 == 0 else "127.0.0.3", ctl, token))
        time.sleep(0.3)
    # A dripping connection is closed at the authentication deadline (3 s),
    # not held for ever: its attacker had to open it again.
    time.sleep(2.5)
    reopened = sum(a.reopened for a in attackers[2:]) - 20
    for a in attackers:
        a.stop()
    ok = [t for t in times if t is not None]
    check(len(ok) == len(times) and max(ok) < 1.0,
          "the operator gets in within 1 s beside 60 idle and dripping connections: %r" % times)
    check(reopened >= 20, "the dripping connections were closed at the deadline (%d reopened)"
          % reopened)
    if ok:
        print("MEASURE: lock-out: operator in after %.1f / %.1f ms (median / worst of %d)"
              % (sorted(ok)[len(ok) // 2] * 1e3, max(ok) * 1e3, len(ok)), file=sys.stderr)
    rd.report("lock-out", t_start + 0.5)


def guessing(ctl, token, rd, log, seconds=5.0):
    """Wrong tokens from 16 parallel connections of one address: answered
    one after another, ever more slowly; the operator, from another address,
    gets in meanwhile; the log gets a few lines, not one per guess."""
    def warnings():
        with open(log) as f:
            return sum(1 for ln in f if " warn control: " in ln and "not authenticated" in ln)
    lines_before = warnings()
    count, stop = [0], [False]

    def guesser(k):
        while not stop[0]:
            try:
                s = connect_from("127.0.0.2", ctl, 5.0)
                s.sendall(b'{"cmd":"auth","token":"guess%d-%f"}\n' % (k, time.time()))
                if b"authentication failed" in s.recv(4096):
                    count[0] += 1
                s.close()
            except OSError:
                pass

    t_start = time.time()
    ths = [threading.Thread(target=guesser, args=(k,), daemon=True) for k in range(16)]
    for t in ths:
        t.start()
    time.sleep(1.0)
    op = operator_auth("127.0.0.3", ctl, token)
    time.sleep(seconds - 1.0)
    n = count[0]
    stop[0] = True
    for t in ths:
        t.join(6.0)
    rate = n / seconds
    check(rate < 10, "wrong tokens from one address are slowed: %.1f a second" % rate)
    check(op is not None and op < 1.0, "the operator gets in meanwhile: %r" % op)
    lines = warnings() - lines_before
    check(lines <= 3, "failures are logged with a count, not each: %d lines for %d" % (lines, n))
    print("MEASURE: guessing: %d wrong tokens answered in %.0f s from 16 connections (%.1f/s); "
          "operator in after %s ms; %d log lines" % (n, seconds, rate,
                                                    "%.1f" % (op * 1e3) if op else "-", lines),
          file=sys.stderr)
    rd.report("guessing", t_start + 0.5)


def slowloris(http_port, rd, n=200, legit=60):
    """n sockets sending a request head a byte a second (most from another
    address, some from the clients' own), while legit requests are made:
    each is served."""
    head = b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 400
    t_start = time.time()
    slow = [Holders("127.0.0.2", http_port, n - 20, head, 1.0),
            Holders("127.0.0.1", http_port, 20, head, 1.0)]
    time.sleep(3.0)
    served, worst = 0, 0.0
    for _ in range(legit):
        t0 = time.time()
        out, _ = http_raw(http_port, b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                          b"Connection: close\r\n\r\n", timeout=5.0)
        if status_of(out) == 200:
            served += 1
            worst = max(worst, time.time() - t0)
        time.sleep(0.1)
    held = sum(1 for h in slow for s in h.socks if s is not None)
    for h in slow:
        h.stop()
    check(served == legit, "slowloris: %d of %d requests served" % (served, legit))
    print("MEASURE: slowloris: %d of %d requests served beside %d slow sockets (%d connected at "
          "the end), worst %.1f ms" % (served, legit, n, held, worst * 1e3), file=sys.stderr)
    rd.report("slowloris", t_start + 0.5)


def cmd_admission(down, ctl, http_port, token, take, log):
    """admission DOWN CTL HTTP TOKEN TAKE LOG: lock-out, token guessing and
    slowloris against a daemon relaying `play --loop TAKE`, with a client
    on DOWN checking every frame against the take."""
    down, ctl, http_port = int(down), int(ctl), int(http_port)
    rd = TakeChecker(down, take)
    c = Conn(ctl, wait=10.0)
    c.req({"cmd": "auth", "token": token})
    wait_receiving(c)
    c.close()
    lockout(ctl, token, rd)
    slowloris(http_port, rd)
    guessing(ctl, token, rd, log)
    rd.report("all along")
    done()


def cmd_fd_limit(down, ctl, http_port, token, clients):
    """fd-limit DOWN CTL HTTP TOKEN N: N clients on DOWN against a daemon
    whose descriptor limit is below that: the ones past its budget are
    refused and counted, and control and HTTP still answer."""
    down, ctl, http_port, n = int(down), int(ctl), int(http_port), int(clients)
    c = Conn(ctl, wait=10.0)
    c.req({"cmd": "auth", "token": token})
    wait_receiving(c)
    c.close()
    socks = []
    for _ in range(n):
        try:
            socks.append(connect(down, timeout=2.0))
        except OSError:
            pass
    time.sleep(0.5)
    alive_n = 0
    for s in socks:
        try:
            s.settimeout(0.5)
            alive_n += 1 if s.recv(65536) else 0
        except OSError:
            pass
    c = Conn(ctl, wait=5.0)
    r = c.req({"cmd": "auth", "token": token})
    check(r and r.get("ok"), "control answers beside %d clients: %r" % (n, r))
    st = c.req({"cmd": "status"})
    check(st and st.get("ok"), "control status: %r" % (st and st.get("ok")))
    c.close()
    out, _ = http_raw(http_port, b"GET /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      b"Connection: close\r\n\r\n")
    check(status_of(out) == 200, "HTTP answers: %r" % out[:40])
    m = re.search(rb'pnb_accept_refused_total\{reason="fds"\} (\d+)', out)
    refused = int(m.group(1)) if m else 0
    check(refused > 0, "refused accepts are counted in /metrics: %r" % (m and m.group(0)))
    check(alive_n > 0 and alive_n < n, "some clients are served, the rest refused: %d of %d"
          % (alive_n, n))
    print("MEASURE: fd-limit: %d of %d clients served, %d refused (fds), control and HTTP "
          "answered" % (alive_n, n, refused), file=sys.stderr)
    for s in socks:
        s.close()
    done()


def cmd_record_again(ctl):
    """record-again CTL: a recording of a second starts and stops with its
    frames; prints "ok", or "bad" and the replies."""
    ok, replies = short_take(Conn(int(ctl)), "take3.bvh", 1.0, 60)
    print("ok" if ok else "bad %r %r" % replies)


# ---- test_eval_cli.sh -----------------------------------------------------

def cmd_eval_json(path):
    """eval-json FILE: `eval --json` of the shipped model on the kata library
    (--split all) has every method at every gap and the protocol."""
    d = load_json(path)
    p = d["protocol"]
    methods = {"zero-velocity", "linear", "hermite", "inertialization", "dead-blending",
               "connector", "truth"}
    keys = ("windows", "mpjpe_cm", "l2p", "foot_skate_cm", "jerk_m_s3", "join_cm_per_frame",
            "bone_spread_cm", "root_cm", "pose_cm")
    by_gap = {}
    for r in d["results"]:
        by_gap.setdefault(r["gap"], set()).add(r["method"])
        assert all(isinstance(r[k], (int, float)) and math.isfinite(r[k]) for k in keys), r
        if r["method"] == "truth":
            assert r["mpjpe_cm"] == 0 and r["l2p"] == 0, r
        else:
            assert r["mpjpe_cm"] > 0, r
    assert by_gap == {5: methods, 15: methods, 30: methods}, by_gap
    assert p["split"] == "all" and p["map"] == "pn" and p["context"] == 10, p
    assert p["rate_fps"] == 30 and p["clips"] == 9 and p["eval_clips"] == 9, p
    assert p["inertialization"] == "spring" and p["halflife_ms"] == 100, p
    w = p["smooth_jerk_weight"]  # the runtime's default follows the gap
    assert set(w) == {"5", "15", "30"} and w["5"] == w["15"] < w["30"], w
    assert len(p["l2p_std"]) == 63 and min(p["l2p_std"]) > 0, p


def cmd_eval_svg(folder):
    """eval-svg DIR: the SVGs of `eval --plots DIR` are well-formed, the
    trajectories with height and top view."""
    ns = "{http://www.w3.org/2000/svg}"
    svgs = sorted(glob.glob(folder + "/*.svg"))
    assert svgs
    for path in svgs:
        root = ET.parse(path).getroot()
        text = " ".join(t.text or "" for t in root.iter(ns + "text"))
        if "trajectories" in path:
            lines = root.findall(".//" + ns + "polyline")
            # Truth, linear, inertialization and the connector in each of
            # 3 joints x 2 views.
            assert len(lines) == 4 * 3 * 2, (path, len(lines))
            for j in ("Head", "RightHand", "LeftHand"):
                assert j + ": height" in text and j + ": top view" in text, (path, j)
            for m in ("truth", "linear", "inertialization", "connector"):
                assert m in text, (path, m)
        else:
            assert len(root.findall(".//" + ns + "rect")) > 3 * 6, path


# ---- test_cli.sh ------------------------------------------------------------

def cmd_members(sidecar):
    """members SIDECAR: the model's member count (1 when the header names
    none)."""
    print(load_json(sidecar)["header"].get("members", 1))


def cmd_ensemble_sidecar(sidecar, n):
    """ensemble-sidecar SIDECAR N: the sidecar of `ensemble` has N members,
    their commands and losses."""
    d, n = load_json(sidecar), int(n)
    assert d['header']['members'] == n, d['header']
    assert len(d['member_commands']) == n and 'train' in d['member_commands'][n - 1]
    assert set(d['metrics']) == {'member%d_connector_val_loss' % k for k in range(n)}
    assert d['command'].startswith('pnbridge ensemble -o')


def cmd_ensemble_blocks(first, out):
    """ensemble-blocks FIRST OUT: the ensemble's sidecar OUT stores the
    filter bank once (format 3: every member's floats but the shared ones
    after the first), with the members of the model of sidecar FIRST, and
    keeps FIRST's gate bounds and training skeleton."""
    a, b = load_json(first), load_json(out)
    ma, mb = a['header'].get('members', 1), b['header']['members']
    sa, sb = a['header'].get('shared_floats', 0), b['header']['shared_floats']
    floats = (a['header']['block_bytes'] // 4 + (ma - 1) * sa) // ma
    assert b['model_format_version'] == 3 and sb > 0, b['header']
    assert b['header']['block_bytes'] == 4 * (mb * floats - (mb - 1) * sb), b['header']
    for key in ('gate', 'skeleton'):
        assert b.get(key) == a.get(key), key


def cmd_other_stats(sidecar, out):
    """other-stats SIDECAR OUT: writes to OUT the sidecar with one feature
    mean moved, a model of other statistics."""
    d = load_json(sidecar)
    d['features']['mean'][5] += 0.5
    with open(out, 'w') as f:
        json.dump(d, f)


# ---- test_eval_cli.sh: what `eval --json` records ----------------------------

def protocol(path):
    return load_json(path)["protocol"]


def cmd_eval_raw(path):
    """eval-raw FILE: --smooth 0 --inertialization quintic is recorded."""
    p = protocol(path)
    assert p["smooth_jerk_weight"] == {"5": 0, "15": 0, "30": 0}, p
    assert p["inertialization"] == "quintic" and p["blend_ms"] == "the whole gap", p
    assert "halflife_ms" not in p, p


def cmd_eval_reverse(path, flip):
    """eval-reverse FILE on|off: --reverse FLIP is recorded."""
    p = protocol(path)
    assert p["reverse_averaging"] == (flip == "on"), p


def cmd_eval_switches(mirror, bones, default):
    """eval-switches MIRROR BONES DEFAULT: --mirror off and --bones off are
    recorded in their files, both on in DEFAULT's."""
    p, d = protocol(mirror), protocol(default)
    assert p["mirror_averaging"] is False and d["mirror_averaging"] is True
    p = protocol(bones)
    assert p["bone_fit"] is False and d["bone_fit"] is True


def cmd_eval_pair(pair, single):
    """eval-pair PAIR SINGLE: an ensemble of a model with itself records
    twice its members and gives its figures."""
    p, s = load_json(pair), load_json(single)
    assert p["protocol"]["members"] == 2 * s["protocol"]["members"] >= 2, p["protocol"]
    c = [[r for r in d["results"] if r["method"] == "connector"][0] for d in (p, s)]
    assert abs(c[0]["mpjpe_cm"] - c[1]["mpjpe_cm"]) < 1e-6 * max(1, c[1]["mpjpe_cm"]), c


# ---- small ones -------------------------------------------------------------

def wait_port(port, timeout=10.0):
    """Whether HOST:port accepts within timeout s."""
    end = time.time() + timeout
    while time.time() < end:
        try:
            socket.create_connection((HOST, port), 0.5).close()
            return True
        except OSError:
            time.sleep(0.05)
    return False


def cmd_free_ports(n):
    """free-ports N: N free loopback ports on one line, all different."""
    print(*free_ports(int(n)))


def cmd_wait_port(port):
    """wait-port PORT: exits 0 once PORT accepts, 1 after 10 s."""
    sys.exit(0 if wait_port(int(port)) else 1)


def cmd_port_open(port):
    """port-open PORT: exits 0 when something accepts on PORT, else 1."""
    sys.exit(0 if port_open(int(port)) else 1)


def cmd_hold_port(port, seconds):
    """hold-port PORT SECONDS: listens on 0.0.0.0:PORT for SECONDS (a busy
    port)."""
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("0.0.0.0", int(port)))
    s.listen()
    time.sleep(float(seconds))


def cmd_json(path, *keys):
    """json FILE KEY...: prints FILE's value at KEY... ("-" reads standard
    input); exits 1 with a line on stderr when a key is missing."""
    doc = load_json(path)
    for k in keys:
        if isinstance(doc, list):
            k = int(k)
        elif not isinstance(doc, dict) or k not in doc:
            sys.exit("driver.py json: %s has no %s" % (path, " ".join(keys)))
        doc = doc[k]
    print(doc)


COMMANDS = {name[4:].replace("_", "-"): f for name, f in sorted(globals().items())
            if name.startswith("cmd_")}


def main(argv):
    if len(argv) < 2 or argv[1] not in COMMANDS:
        print("usage: python3 tests/driver.py SUBCOMMAND ARGS...\n", file=sys.stderr)
        for f in COMMANDS.values():
            print("  " + f.__doc__.split("\n")[0], file=sys.stderr)
        return 2
    COMMANDS[argv[1]](*argv[2:])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
