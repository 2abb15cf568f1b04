#!/usr/bin/env python3
"""Holds the bridge's process up (SIGSTOP, then SIGCONT) a few times while
`pnbridge play` streams at 120 fps, the way a loaded machine or a long page
fault would, and checks after each pause that the bridge still measures
120 fps for the avatar, still sends 120 frames a second, and accepts a cue.
Found by the soak (tests/soak/README.md): after such a pause the frames the
kernel had buffered arrive in one read, their near-zero intervals pulled
the splicer's period estimate down (net/splicer.c), and it never recovered.

    python3 tests/soak/pause.py [--bin build/pnbridge] [--pauses 4] [--pause-s 0.4]

Exits 0 when every check holds, 1 otherwise.  Runs from the repository
root (the shipped model and kata library are the defaults).  About 15 s.
"""
import os, signal, subprocess, sys, threading, time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import driver  # tests/driver.py

root = driver.ROOT
p = driver.soak_options(__doc__)
p.add_argument("--pauses", type=int, default=4)
p.add_argument("--pause-s", type=float, default=0.4)
a = p.parse_args()

up, binp, ctl = driver.free_ports(3)
play = subprocess.Popen([a.bin, "play", "--port", str(up), "--loop", "--format", "binary",
                         os.path.join(root, "recordings", "performance.bvh")],
                        stderr=subprocess.DEVNULL)
run = subprocess.Popen([a.bin, "run", "--upstream", "127.0.0.1:%d" % up,
                        "--listen", "binary:127.0.0.1:%d" % binp, "--control", "127.0.0.1:%d" % ctl,
                        "--http", "off"], cwd=root, stderr=subprocess.DEVNULL)
fails = 0
try:
    c = driver.Conn(ctl, wait=10.0)
    frames = [0]
    threading.Thread(target=driver.count_frames, args=(binp, frames), daemon=True).start()
    time.sleep(2.0)

    def check(what):
        global fails
        rate = c.status()["avatars"][0]["rate"]
        n0 = frames[0]
        time.sleep(1.0)
        out = frames[0] - n0
        cue = c.req({"cmd": "cue", "segment": "men-uchi"})
        ok = abs(rate - 120) < 1 and 110 <= out <= 130 and cue.get("ok") is True
        fails += not ok
        print("%-24s avatar rate %-9.4g output %4d frames/s  cue: %-40s %s" % (
            what, rate, out, cue.get("error", "accepted")[:40], "ok" if ok else "FAIL"))
        time.sleep(1.5)  # the clip plays out before the next pause

    check("before")
    for k in range(a.pauses):
        run.send_signal(signal.SIGSTOP)
        time.sleep(a.pause_s)
        run.send_signal(signal.SIGCONT)
        time.sleep(0.5)
        check("after pause %d (%.1f s)" % (k + 1, a.pause_s))
finally:
    play.kill()
    run.send_signal(signal.SIGCONT)
    run.terminate()
    run.wait()
print("pause:", "PASS" if fails == 0 else "FAIL (%d checks)" % fails)
sys.exit(1 if fails else 0)
