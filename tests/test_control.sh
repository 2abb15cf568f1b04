#!/bin/bash
# The control channel end to end, against the real daemon (`pnbridge run`)
# on free loopback ports: status, clients, bad JSON (the connection stays),
# an unknown command, the reserved commands, record paths refused, a line
# over 64 KiB (closed), several lines per read and a line cut across reads,
# the idle timeout, the 16-connection limit, a client that never reads its
# replies, the token (required first, wrong closes, right works, never
# echoed), and, with the shared data, a recording checked with `info`.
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
tmp=${PNB_TEST_TMP:-/tmp}/control.$$
. "$(dirname "$0")/lib.sh"
mkdir -p "$tmp/rec"

# Free ports, all held at once so that they differ.
read -r up down ctl ctl2 < <(free_ports 4)


take=${PNB_SHARED_DATA:-../shared/data}/axis-neuron/goldnotch-take-120fps-nodisp.bvh
have_up=0
if [ -f "$take" ]; then
    "$bin" play --port "$up" --loop "$take" 2>"$tmp/play.err" &
    pids+=($!)
    have_up=1
else
    echo "SKIP (part): shared data not found; recording not checked"
fi

# The idle timeout is shortened for the test (PNB_CONTROL_IDLE_MS).
PNB_CONTROL_IDLE_MS=3000 "$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$down" \
    --control "127.0.0.1:$ctl" --http off --record-dir "$tmp/rec" --log-level info \
    --model none 2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)
check "the daemon listens on the control port" wait_port "$ctl"

cat >"$tmp/lib.py" <<'EOF'
import json, socket, sys, time
passes = fails = 0
def check(cond, what):
    global passes, fails
    if cond: passes += 1
    else:
        fails += 1
        print("FAIL:", what, file=sys.stderr)
def done():
    print("%d %d" % (passes, fails))
    sys.exit(0)

class Conn:
    def __init__(self, port, rcvbuf=None):
        self.s = socket.socket()
        if rcvbuf: self.s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.s.settimeout(5)
        self.s.connect(("127.0.0.1", port))
        self.buf = b""
    def send(self, data): self.s.sendall(data)
    def line(self):
        """The next reply line, or None at EOF, reset or timeout."""
        while b"\n" not in self.buf:
            try: chunk = self.s.recv(65536)
            except OSError: return None
            if not chunk: return None
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line
    def req(self, obj):
        self.send((obj if isinstance(obj, bytes) else json.dumps(obj).encode()) + b"\n")
        line = self.line()
        try: return json.loads(line) if line is not None else None
        except ValueError: return {"unparsable": line}
    def closed(self, timeout=5.0):
        """True when the server closes (FIN or RST) within timeout."""
        self.s.settimeout(timeout)
        try:
            while True:
                chunk = self.s.recv(65536)
                if not chunk: return True
        except (ConnectionResetError, BrokenPipeError): return True
        except socket.timeout: return False
    def close(self): self.s.close()
    def bye(self):
        """Closes gracefully: our FIN, then the server's, which it sends in
        the same loop turn as it frees the connection's slot."""
        try:
            self.s.shutdown(socket.SHUT_WR)
            self.closed(2.0)
        except OSError: pass
        self.s.close()

def fill(port, n, tries=5):
    """n connections, each served once.  Closes the server has not seen
    yet (a FIN is read a loop turn later) can hold a slot for a moment:
    then everything is closed and tried again."""
    for _ in range(tries):
        conns = [Conn(port) for _ in range(n)]
        if all((k.req({"cmd": "clients"}) or {}).get("ok") for k in conns): return conns
        for k in conns: k.bye()
        time.sleep(0.2)
    return []

def err_has(reply, needle):
    return bool(reply) and reply.get("ok") is False and needle in reply.get("error", "")
EOF

python3 - "$ctl" "$have_up" "$tmp/rec" >"$tmp/py1.out" <<'EOF'
import json, os, sys, time
sys.path.insert(0, os.path.dirname(sys.argv[3]))
from lib import *
port, have_up, rec = int(sys.argv[1]), sys.argv[2] == "1", sys.argv[3]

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
    end = time.time() + 10
    while time.time() < end:
        st = c.req({"cmd": "status"})["status"]
        if st["upstream"]["state"] == "receiving" and st["upstream"]["frames"] > 30: break
        time.sleep(0.1)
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
EOF
check "control checks ran" test -s "$tmp/py1.out"
read -r p f <"$tmp/py1.out" || { p=0; f=1; }
pass=$((pass + p)) fail=$((fail + f))
check "the slow reader is logged" grep -q "does not read its replies" "$tmp/run.err"
check "the refusal is logged" grep -q "refused" "$tmp/run.err"

if [ "$have_up" = 1 ]; then
    check "the recording is a BVH that info reads" "$bin" info --json "$tmp/rec/take1.bvh" \
        >"$tmp/info.json"
    frames=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["frames"])' \
        "$tmp/info.json" 2>/dev/null)
    said=$(cat "$tmp/rec/frames.txt" 2>/dev/null)
    check "the file holds the frames the stop reply gave ($frames vs $said)" \
        test -n "$frames" -a "$frames" = "$said"
fi

# The token: required first, checked in constant time, never echoed.
# This daemon also gets a corrupt model: it must still serve, as a plain
# relay, and say why in /status and once in its log.
token="t0k3n-$$-secret"
head -c 5000 /dev/urandom >"$tmp/bad.pnm"
"$bin" run --upstream "127.0.0.1:$up" --listen off --control "127.0.0.1:$ctl2" --http off \
    --control-token "$token" --record-dir "$tmp/rec" --log-level debug --model "$tmp/bad.pnm" \
    2>"$tmp/run2.err" &
run2=$!
pids+=($run2)
check "the second daemon listens" wait_port "$ctl2"
python3 - "$ctl2" "$token" "$tmp/rec" >"$tmp/py2.out" <<'EOF'
import os, sys
sys.path.insert(0, os.path.dirname(sys.argv[3]))
from lib import *
port, token = int(sys.argv[1]), sys.argv[2]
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
EOF
check "token checks ran" test -s "$tmp/py2.out"
read -r p f <"$tmp/py2.out" || { p=0; f=1; }
pass=$((pass + p)) fail=$((fail + f))
check "the corrupt model is logged once" [ "$(grep -c 'splice off, passthrough only' "$tmp/run2.err")" -eq 1 ]
check "the log never holds the token" bash -c "! grep -q -- '$token' '$tmp/run2.err'"

# A clean stop: SIGTERM, exit 0, nothing left open.
kill -TERM "$run_pid" "$run2"
wait "$run_pid"
check "the daemon exits 0 on SIGTERM" test $? -eq 0
wait "$run2"
check "the token daemon exits 0 on SIGTERM" test $? -eq 0
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err' '$tmp/run2.err'"

echo "test_control: $pass passed, $fail failed"
if [ "$fail" -ne 0 ]; then
    echo "--- daemon log (tail)" >&2
    tail -20 "$tmp/run.err" >&2
fi
[ "$fail" -eq 0 ]
