#!/usr/bin/env python3
"""Delivers `pnbridge play`'s frames to the bridge through a proxy that holds
every PAIR-th frame back and sends it together with the next one, the way a
loaded machine or a congested link bunches frames, and checks that the
bridge still measures 120 fps for the avatar and sends 120 frames a second.
The splicer's rate estimate was a mean of the intervals over 1 ms; with
bunched frames it read about 100 fps, outside the 3 % window that snaps it
to 120, and a clip then played interpolated (found as a rare failure of
test_splice_live under ASan).  The estimate is now a median.

    python3 tests/soak/jitter.py [--bin build/pnbridge] [--pair 5] [--seconds 6]

Exits 0 when every check holds, 1 otherwise.  Runs from the repository
root (the shipped model and kata library are the defaults).  About 10 s.
"""
import json, os, socket, subprocess, sys, threading, time

import axisbin

root = axisbin.ROOT
p = axisbin.parser(__doc__)
p.add_argument("--pair", type=int, default=5)
p.add_argument("--seconds", type=float, default=6.0)
a = p.parse_args()


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    n = s.getsockname()[1]
    s.close()
    return n


def connect(port, until):
    while True:
        try:
            return socket.create_connection(("127.0.0.1", port), 1)
        except OSError:
            if time.time() > until:
                raise
            time.sleep(0.05)


up, proxy_port, binp, ctl = free_port(), free_port(), free_port(), free_port()
play = subprocess.Popen([a.bin, "play", "--port", str(up), "--loop", "--format", "binary",
                         os.path.join(root, "recordings", "performance.bvh")],
                        stderr=subprocess.DEVNULL)
lsock = socket.socket()
lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
lsock.bind(("127.0.0.1", proxy_port))
lsock.listen(1)


def proxy():
    """Accepts the bridge, then relays play's frames, every a.pair-th one
    held back and sent with the next."""
    down, _ = lsock.accept()
    down.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    src = connect(up, time.time() + 10)
    buf, held, n = b"", b"", 0
    while True:
        d = src.recv(65536)
        if not d:
            return
        frames, buf = axisbin.split_frames(buf + d)
        for frame in frames:
            n += 1
            if n % a.pair == 0:
                held = frame
                continue
            try:
                down.sendall(held + frame)
            except OSError:
                return
            held = b""


threading.Thread(target=proxy, daemon=True).start()
run = subprocess.Popen([a.bin, "run", "--upstream", "127.0.0.1:%d" % proxy_port,
                        "--listen", "binary:127.0.0.1:%d" % binp, "--control",
                        "127.0.0.1:%d" % ctl, "--http", "off"], cwd=root,
                       stderr=subprocess.DEVNULL)
fails = 0
try:
    c = connect(ctl, time.time() + 10)
    c.settimeout(5)
    f = c.makefile("rwb")

    def status():
        f.write(b'{"cmd":"status"}\n')
        f.flush()
        return json.loads(f.readline())["status"]

    frames = [0]
    connect(binp, time.time() + 10).close()  # the listener is up
    threading.Thread(target=axisbin.count_frames, args=(binp, frames), daemon=True).start()
    time.sleep(2.0)
    rates, end = [], time.time() + a.seconds
    n0, t0 = frames[0], time.time()
    while time.time() < end:
        av = status().get("avatars") or [{}]
        rates.append(av[0].get("rate"))
        time.sleep(0.2)
    out = (frames[0] - n0) / (time.time() - t0)
    off = [r for r in rates if r != 120]
    ok = len(rates) > 0 and not off and 110 <= out <= 130
    fails += not ok
    print("every %d-th frame bunched with the next: avatar rate 120 in %d of %d samples%s; "
          "output %.1f frames/s  %s" % (a.pair, len(rates) - len(off), len(rates),
                                       " (others: %s)" % sorted(set(off))[:5] if off else "",
                                       out, "ok" if ok else "FAIL"))
finally:
    play.kill()
    run.terminate()
    run.wait()
print("jitter:", "PASS" if fails == 0 else "FAIL")
sys.exit(1 if fails else 0)
