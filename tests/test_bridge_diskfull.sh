#!/bin/bash
# Disk full while recording, through the bridge (issue 9).  A 512 KiB tmpfs
# is the daemon's --record-dir; `pnbridge play` streams the shipped
# recordings/performance.bvh at 120 fps into `pnbridge run --model none`
# (the relay alone), and a recording started over the control channel
# fills the disk in some 7 s.  Checked:
# - the daemon logs exactly one error line for it, naming ENOSPC;
# - the recording ends: /status (HTTP) and the control channel's status
#   show none, and `record stop` says "not recording";
# - a downstream client connected before it all keeps its connection and
#   keeps getting frames at the stream's rate after the disk filled;
# - the partial file reads strictly (src/recorder.h promises truncation to
#   the last complete frame and a patched count on a write error), with
#   the frame count the error line gave, and also with --lenient;
# - a new recording on the full disk is refused with the reason and
#   leaves no file; once space is freed, recording works again;
# - SIGTERM still ends the daemon with 0 and no handle left open.
# Needs root (mount); exits 77 (skipped) when tmpfs cannot be mounted.
set -u
bin=${PNB_BINARY:?PNB_BINARY not set}
src=${PNB_SOURCE_DIR:-$(cd "$(dirname "$0")/.." && pwd)}
perf=$src/recordings/performance.bvh
if ! command -v python3 >/dev/null; then
    echo "SKIP: python3 not found"
    exit 77
fi
if [ ! -f "$perf" ]; then
    echo "SKIP: $perf not found"
    exit 77
fi
tmp=${PNB_TEST_TMP:-/tmp}/diskfull.$$
mnt=$tmp/rec
. "$(dirname "$0")/lib.sh"
mkdir -p "$mnt"
mounted=0
cleanup_extra() {
    if [ "$mounted" = 1 ]; then
        umount "$mnt" 2>/dev/null || umount -l "$mnt" 2>/dev/null ||
            echo "warning: could not unmount $mnt" >&2
    fi
}
if [ "$(id -u)" != 0 ]; then
    echo "SKIP: mounting a tmpfs needs root (uid $(id -u))"
    exit 77
fi
if ! out=$(mount -t tmpfs -o size=512k,mode=0755 tmpfs "$mnt" 2>&1); then
    echo "SKIP: cannot mount a tmpfs on $mnt: $out"
    exit 77
fi
mounted=1


read -r up down ctl http < <(free_ports 4)

"$bin" play --port "$up" --loop "$perf" 2>"$tmp/play.err" &
pids+=($!)
"$bin" run --upstream "127.0.0.1:$up" --listen "text:127.0.0.1:$down" \
    --control "127.0.0.1:$ctl" --http "127.0.0.1:$http" --record-dir "$mnt" \
    --log-level info --model none 2>"$tmp/run.err" &
run_pid=$!
pids+=($run_pid)

python3 - "$down" "$ctl" "$http" "$mnt" "$tmp/run.err" >"$tmp/py.out" <<'EOF'
import json, os, re, socket, sys, threading, time
down, ctl, http = (int(a) for a in sys.argv[1:4])
mnt, log = sys.argv[4], sys.argv[5]
passes = fails = 0
def check(cond, what):
    global passes, fails
    if cond: passes += 1
    else:
        fails += 1
        print("FAIL:", what, file=sys.stderr)

def connect(port, timeout=10.0):
    end = time.time() + timeout
    while True:
        try: return socket.create_connection(("127.0.0.1", port), 1.0)
        except OSError:
            if time.time() > end: raise
            time.sleep(0.05)

class Control:
    def __init__(self):
        self.s = connect(ctl)
        self.s.settimeout(5)
        self.f = self.s.makefile("rwb")
    def req(self, obj):
        self.f.write((json.dumps(obj) + "\n").encode())
        self.f.flush()
        line = self.f.readline()
        return json.loads(line) if line else None

def http_status():
    s = connect(http)
    s.settimeout(5)
    s.sendall(b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
    data = b""
    while True:
        chunk = s.recv(65536)
        if not chunk: break
        data += chunk
    s.close()
    head, _, body = data.partition(b"\r\n\r\n")
    return json.loads(body) if head.startswith(b"HTTP/1.1 200") else None

# A downstream client, connected before everything and read all along:
# frames end with "||"; the arrival time of each is kept.
class Reader(threading.Thread):
    def __init__(self):
        super().__init__(daemon=True)
        self.s = connect(down)
        self.s.settimeout(None)
        self.times, self.eof = [], False
    def run(self):
        tail = b""
        while True:
            try: chunk = self.s.recv(65536)
            except OSError: chunk = b""
            if not chunk:
                self.eof = True
                return
            n = (tail + chunk).count(b"||")
            tail = (tail + chunk)[-1:]
            now = time.time()
            self.times.extend([now] * n)
    def since(self, t): return sum(1 for x in self.times if x >= t)

rd = Reader()
rd.start()
c = Control()
end = time.time() + 10
st = {}
while time.time() < end:
    st = c.req({"cmd": "status"})["status"]
    if st["upstream"]["state"] == "receiving" and st["upstream"]["frames"] > 30: break
    time.sleep(0.1)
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

hs = http_status()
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
print("%d %d" % (passes, fails))
EOF
check "the disk-full checks ran" test -s "$tmp/py.out"
read -r p f <"$tmp/py.out" || { p=0; f=1; }
pass=$((pass + p)) fail=$((fail + f))

# The partial file: strictly readable, with the frames the log gave.
said=$(cat "$tmp/frames.txt" 2>/dev/null || echo -1)
check "the partial take reads strictly" "$bin" info --json "$mnt/take.bvh" >"$tmp/info.json"
frames=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["frames"])' \
    "$tmp/info.json" 2>/dev/null)
check "it holds the $said frames the log gave (info: ${frames:-none})" \
    test -n "$frames" -a "$frames" = "$said" -a "$said" -gt 0
check "and reads leniently" "$bin" info --lenient "$mnt/take.bvh" >/dev/null

# Space back: recording works again, in the same daemon.
rm -f "$mnt/take.bvh" "$mnt/take.json"
python3 - "$ctl" >"$tmp/py2.out" <<'EOF'
import json, socket, sys, time
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])), 5)
f = s.makefile("rwb")
def req(o):
    f.write((json.dumps(o) + "\n").encode()); f.flush()
    return json.loads(f.readline())
a = req({"cmd": "record", "action": "start", "path": "take3.bvh"})
time.sleep(1.0)
b = req({"cmd": "record", "action": "stop"})
print("ok" if a.get("ok") and b.get("ok") and b.get("frames", 0) > 60 else "bad %r %r" % (a, b))
EOF
check "recording works again once space is freed: $(cat "$tmp/py2.out")" \
    test "$(cat "$tmp/py2.out")" = ok
check "the new take reads strictly" "$bin" info "$mnt/take3.bvh" >/dev/null

kill -TERM "$run_pid"
wait "$run_pid"
check "the daemon exits 0 on SIGTERM" test $? -eq 0
check "no handle left open" bash -c "! grep -q 'left open' '$tmp/run.err'"

echo "test_bridge_diskfull: $pass passed, $fail failed"
if [ "$fail" -ne 0 ]; then
    echo "--- daemon log (tail)" >&2
    tail -20 "$tmp/run.err" >&2
fi
[ "$fail" -eq 0 ]
