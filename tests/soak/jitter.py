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
import os, socket, subprocess, sys, threading, time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import driver  # tests/driver.py

root = driver.ROOT
p = driver.soak_options(__doc__)
p.add_argument("--pair", type=int, default=5)
p.add_argument("--seconds", type=float, default=6.0)
a = p.parse_args()


up, proxy_port, binp, ctl = driver.free_ports(4)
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
    src = driver.connect(up, wait=10.0)
    buf, held, n = b"", b"", 0
    while True:
        d = src.recv(65536)
        if not d:
            return
        frames, buf = driver.split_frames(buf + d)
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
    c = driver.Conn(ctl, wait=10.0)
    frames = [0]
    driver.connect(binp, wait=10.0).close()  # the listener is up
    threading.Thread(target=driver.count_frames, args=(binp, frames), daemon=True).start()
    time.sleep(2.0)
    rates, end = [], time.time() + a.seconds
    n0, t0 = frames[0], time.time()
    while time.time() < end:
        av = c.status().get("avatars") or [{}]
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
