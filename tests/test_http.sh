#!/bin/bash
# The HTTP server end to end, against the real daemon (`pnbridge run`) on
# free loopback ports: /status (JSON) and /metrics (Prometheus text) parse,
# /healthz, /, 404, 405 with Allow, HEAD, 400 for malformed heads, 431 for
# a head over 8 KiB, 505, keep-alive and pipelining, Connection: close, the
# head timeout (slowloris; shortened by PNB_HTTP_HEAD_TIMEOUT_MS), the
# 64-connection limit, and a clean stop.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
if ! "$bin" run --help >/dev/null 2>&1; then
    echo "SKIP: 'pnbridge run' is not available in $bin"
    exit 77
fi
if ! command -v python3 >/dev/null; then
    echo "SKIP: python3 not found"
    exit 77
fi
tmp=${PNB_TEST_TMP:-/tmp}/http.$$
. "$(dirname "$0")/lib.sh"

read -r up http < <(free_ports 2)

# No upstream on purpose: the status then reads "disconnected" or
# "connecting", and the server must answer all the same.
token="h77p-$$-secret"
PNB_HTTP_HEAD_TIMEOUT_MS=1500 "$bin" run --upstream "127.0.0.1:$up" --listen off --control off \
    --control-token "$token" --http "127.0.0.1:$http" --log-level info 2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)

python3 - "$http" "$token" >"$tmp/py.out" <<'EOF'
import http.client, json, re, socket, sys, time
port, token = int(sys.argv[1]), sys.argv[2].encode()
passes = fails = 0
def check(cond, what):
    global passes, fails
    if cond: passes += 1
    else:
        fails += 1
        print("FAIL:", what, file=sys.stderr)

end = time.time() + 10
while time.time() < end:
    try:
        socket.create_connection(("127.0.0.1", port), 0.5).close()
        break
    except OSError:
        time.sleep(0.05)

def get(path, method="GET", headers=None, conn=None):
    c = conn or http.client.HTTPConnection("127.0.0.1", port, timeout=5)
    c.request(method, path, headers=headers or {})
    r = c.getresponse()
    body = r.read()
    if not conn: c.close()
    return r, body

def raw(data, timeout=5.0, wait_close=True):
    """Sends bytes, returns everything read until the server closes (or
    the timeout), and whether it closed."""
    s = socket.create_connection(("127.0.0.1", port), timeout)
    try: s.sendall(data)
    except OSError: pass
    out, closed = b"", False
    s.settimeout(timeout)
    try:
        while True:
            chunk = s.recv(65536)
            if not chunk:
                closed = True
                break
            out += chunk
            if not wait_close and b"\r\n\r\n" in out: break
    except ConnectionResetError: closed = True
    except socket.timeout: pass
    s.close()
    return out, closed

def status_of(resp):
    m = re.match(rb"HTTP/1\.1 (\d{3}) ", resp)
    return int(m.group(1)) if m else None

# /status: JSON with the upstream state.
r, body = get("/status")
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
r, body = get("/status?pretty=1&x")
check(r.status == 200 and json.loads(body), "/status with a query")

# /metrics: every line a comment or "name{labels} value".
r, body = get("/metrics")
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

r, body = get("/healthz")
check(r.status == 200 and body == b"ok\n", "/healthz: %d %r" % (r.status, body))
r, body = get("/")
check(r.status == 200 and r.getheader("Content-Type", "").startswith("text/html"), "/ is HTML")
check(b"pnbridge" in body and b'href="/status"' in body and b'href="/metrics"' in body,
      "/ names pnbridge and links /status and /metrics")
for path in ["/nope", "/status/", "/STATUS", "/metrics.txt"]:
    r, body = get(path)
    check(r.status == 404, "%s 404 (%d)" % (path, r.status))

# Methods: 405 with Allow; HEAD is the head of GET.
for m in ["POST", "PUT", "DELETE", "OPTIONS", "PATCH"]:
    r, body = get("/status", method=m)
    check(r.status == 405, "%s 405 (%d)" % (m, r.status))
    check("GET" in (r.getheader("Allow") or ""), "%s Allow: %r" % (m, r.getheader("Allow")))
r, body = get("/healthz", method="HEAD")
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
    out, closed = raw(req)
    check(status_of(out) == want, "%r...: %r, wanted %d" % (req[:24], out[:40], want))
    check(closed, "%r... closed" % req[:24])
    check(b"Connection: close" in out, "%r... says Connection: close" % req[:24])
# A bare-LF request is fine.
out, closed = raw(b"GET /healthz HTTP/1.0\n\n")
check(status_of(out) == 200 and out.endswith(b"\r\n\r\nok\n") and closed, "bare LF, HTTP/1.0")

# Keep-alive: several requests on one connection, and pipelined ones.
c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
codes = [get(p, conn=c)[0].status for p in ["/healthz", "/status", "/nope", "/metrics"]]
check(codes == [200, 200, 404, 200], "keep-alive: %r" % codes)
c.close()
out, closed = raw(b"GET /healthz HTTP/1.1\r\nHost: a\r\n\r\nGET /nope HTTP/1.1\r\nHost: a\r\n\r\n"
                  b"GET /healthz HTTP/1.1\r\nHost: a\r\nConnection: close\r\n\r\n")
check([int(x) for x in re.findall(rb"HTTP/1\.1 (\d{3}) ", out)] == [200, 404, 200],
      "pipelined: %r" % re.findall(rb"HTTP/1\.1 (\d{3}) ", out))
check(closed and out.endswith(b"ok\n"), "Connection: close closes after the response")

# Slowloris: a head not complete in time gets 408 and a close; a silent
# connection is closed.  The timeout is 1.5 s here.
t0 = time.time()
out, closed = raw(b"GET /status HTTP/1.1\r\nHost: a\r\nX-Slow: 1", timeout=6)
dt = time.time() - t0
check(status_of(out) == 408 and closed, "a stalled head gets 408: %r" % out[:40])
check(1.2 <= dt <= 5, "after the head timeout (%.2f s)" % dt)
t0 = time.time()
out, closed = raw(b"", timeout=6)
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

# The limit: 64 connections; the 65th gets 503.  The head timeout (1.5 s)
# is long enough for the 64 to be held open while the 65th connects.
conns = []
for _ in range(64):
    conns.append(socket.create_connection(("127.0.0.1", port), 5))
time.sleep(0.2)
out, closed = raw(b"GET /healthz HTTP/1.1\r\nHost: a\r\n\r\n", timeout=3)
check(status_of(out) == 503 and closed, "the 65th gets 503: %r" % out[:40])
for s in conns: s.close()
time.sleep(0.5)
r, body = get("/healthz")
check(r.status == 200, "served again once they are gone (%d)" % r.status)
print("%d %d" % (passes, fails))
EOF
check "http checks ran" test -s "$tmp/py.out"
read -r p f <"$tmp/py.out" || { p=0; f=1; }
pass=$((pass + p)) fail=$((fail + f))
check "the refusal is logged" grep -q "http: .* refused" "$tmp/run.err"
check "the timeout is logged" grep -q "request head timed out" "$tmp/run.err"

kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0 on SIGTERM" test $? -eq 0
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err'"

echo "test_http: $pass passed, $fail failed"
if [ "$fail" -ne 0 ]; then
    echo "--- daemon log (tail)" >&2
    tail -20 "$tmp/run.err" >&2
fi
[ "$fail" -eq 0 ]
