#!/usr/bin/env python3
"""The soak of issue 9: a live bridge under a show's worth of abuse.

Runs `pnbridge play --loop --format binary` (120 fps) into `pnbridge run`
with the shipped model and kata library, and for DURATION seconds:
- 100 downstream clients churn: each connects (text or binary listener),
  reads for 0.2 to 5 s (a third read everything, a third read 512 bytes
  every 100 ms, a third never read), then closes (half of them with a RST)
  and connects again;
- 3 steady clients on the binary listener read everything for the whole
  run and check that the FrameIndex of each avatar counts up by one;
- a cue every 2 s on the control channel (men-uchi, kote-uchi, do-uchi,
  tsuki, sune-uchi in turn), a control `status` every second and a
  `clients` every 5 s on the same connection;
- HTTP /status every second and /metrics every 5 s;
- a control flood every 20 s: FLOOD_LINES `status` lines in one write on a
  connection of its own, every reply read (issue 23: the control channel
  must not hold the frame path);
- a slowloris all along: 200 HTTP sockets (180 from 127.0.0.2, 20 from the
  pollers' own 127.0.0.1) sending a request head a byte a second, each
  opened again when the bridge closes it;
- the upstream (play) is killed (SIGKILL) every 30 s and restarted 1 s
  later on the same port;
- the bridge's VmRSS is sampled every 10 s, and its process watched.
Then SIGTERM, which must end the bridge with 0.

Acceptance (exit 0 only when all hold): the bridge never dies and exits 0;
RSS grows by less than 1 MiB from the sample at 1 min to the last one; no
steady client loses a frame (a FrameIndex step other than +1) outside an
upstream gap (from 0.5 s before a kill to 5 s after the restart), none is
disconnected, and each gets 114 to 126 fps in every 10 s window clear of
the gaps (one output frame per input frame, DESIGN §6); every flood is
answered in full and every HTTP poll served.  Also reported:
cues accepted and refused (with the first refusal), the avatar rate the
bridge measures (/status), churn, drops, polls.  Writes OUT/summary.json.

Deterministic seed (random.Random(9)) for the churn; timing is real.
"""
import argparse, json, os, random, selectors, signal, socket, struct, subprocess, sys, threading
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import driver  # tests/driver.py

SEGMENTS = ["men-uchi", "kote-uchi", "do-uchi", "tsuki", "sune-uchi"]
FLOOD_LINES = 4000
FLOOD_EVERY = 20.0
SLOW_SOCKETS = 200


class Soak:
    def __init__(self, a):
        self.a = a
        self.t0 = time.time()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.up, self.text, self.binary, self.ctl, self.http = driver.free_ports(5)
        self.kills = []          # (kill time, restart time) of every upstream restart
        self.rss = []            # (t, kB)
        self.crash = None
        self.cues = {"sent": 0, "ok": 0, "refused": {}}
        self.ctl_polls = {"ok": 0, "fail": 0, "reconnects": 0}
        self.http_polls = {"ok": 0, "fail": 0}
        self.floods = {"sent": 0, "lines": 0, "answered": 0, "fail": 0, "slowest_s": 0.0}
        self.slowloris = {"sockets": 0, "reopened": 0}
        self.churn = {"connects": 0, "connect_fail": 0, "closed_by_us": 0, "rst": 0,
                      "closed_by_server": 0, "bytes": 0}
        self.steady = []
        self.last_status = None
        self.rates = []          # (t, fps) each time /status gives a new avatar rate
        self.first_refusal = None

    def now(self):
        return time.time() - self.t0

    # ---- processes ---------------------------------------------------------
    def start_play(self):
        return subprocess.Popen(
            [self.a.bin, "play", "--port", str(self.up), "--loop", "--format", "binary",
             os.path.join(self.a.root, "recordings", "performance.bvh")],
            stdout=subprocess.DEVNULL, stderr=self.play_log)

    def start(self):
        self.play_log = open(os.path.join(self.a.out, "play.err"), "ab")
        self.run_log = open(os.path.join(self.a.out, "run.err"), "wb")
        self.play = self.start_play()
        # The shipped model and library are the defaults, found from the
        # repository root.
        self.run = subprocess.Popen(
            [self.a.bin, "run", "--upstream", "127.0.0.1:%d" % self.up,
             "--listen", "text:127.0.0.1:%d" % self.text,
             "--listen", "binary:127.0.0.1:%d" % self.binary,
             "--control", "127.0.0.1:%d" % self.ctl, "--http", "127.0.0.1:%d" % self.http,
             "--record-dir", self.a.out, "--log-level", "info"],
            cwd=self.a.root, stdout=subprocess.DEVNULL, stderr=self.run_log)
        end = time.time() + 15
        while time.time() < end:
            try:
                driver.connect(self.ctl, timeout=2.0).close()
                driver.connect(self.binary, timeout=2.0).close()
                return
            except OSError:
                time.sleep(0.1)
        raise SystemExit("soak: the bridge did not start (see %s/run.err)" % self.a.out)

    def alive(self):
        rc = self.run.poll()
        if rc is not None and self.crash is None:
            self.crash = {"t": round(self.now(), 1), "rc": rc}
            self.stop.set()
        return rc is None

    # ---- threads -----------------------------------------------------------
    def upstream_loop(self):
        while not self.stop.wait(self.a.restart_every):
            self.play.kill()
            self.play.wait()
            k = self.now()
            if self.stop.wait(1.0):
                break
            self.play = self.start_play()
            with self.lock:
                self.kills.append((k, self.now()))
        self.play.terminate()
        self.play.wait()

    def monitor_loop(self):
        nxt = 0.0
        while not self.stop.is_set():
            if not self.alive():
                break
            if self.now() >= nxt:
                kb = driver.rss_kb(self.run.pid)
                if kb is not None:
                    self.rss.append((round(self.now(), 1), kb))
                nxt += 10.0
            time.sleep(0.2)

    def control_loop(self):
        c = f = None
        tick, seg = 0, 0
        while not self.stop.wait(1.0):
            tick += 1
            try:
                if c is None:
                    c = driver.connect(self.ctl)
                    f = c.makefile("rwb")
                reqs = [{"cmd": "status"}]
                if tick % 2 == 0:
                    reqs.append({"cmd": "cue", "segment": SEGMENTS[seg % len(SEGMENTS)]})
                    seg += 1
                if tick % 5 == 0:
                    reqs.append({"cmd": "clients"})
                for r in reqs:
                    f.write((json.dumps(r) + "\n").encode())
                    f.flush()
                    line = f.readline()
                    rep = json.loads(line) if line else None
                    if rep is None:
                        raise OSError("control closed")
                    if r["cmd"] == "cue":
                        self.cues["sent"] += 1
                        if rep.get("ok"):
                            self.cues["ok"] += 1
                        else:
                            why = rep.get("error", "?")
                            if self.first_refusal is None:
                                self.first_refusal = (round(self.now(), 1), why)
                            why = why.split(" (")[0]
                            self.cues["refused"][why] = self.cues["refused"].get(why, 0) + 1
                    elif rep.get("ok"):
                        self.ctl_polls["ok"] += 1
                        if r["cmd"] == "status":
                            self.last_status = rep["status"]
                            av = rep["status"].get("avatars") or [{}]
                            rate = av[0].get("rate")
                            if rate is not None and (not self.rates or self.rates[-1][1] != rate):
                                self.rates.append((round(self.now(), 1), rate))
                    else:
                        self.ctl_polls["fail"] += 1
            except (OSError, ValueError):
                self.ctl_polls["fail"] += 1
                self.ctl_polls["reconnects"] += 1
                try:
                    c.close()
                except (OSError, AttributeError):
                    pass
                c = None
        if c:
            c.close()

    def http_loop(self):
        tick = 0
        while not self.stop.wait(1.0):
            tick += 1
            path = "/metrics" if tick % 5 == 0 else "/status"
            try:
                s = driver.connect(self.http)
                s.settimeout(5.0)
                s.sendall(("GET %s HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
                           % path).encode())
                data = b""
                while True:
                    chunk = s.recv(65536)
                    if not chunk:
                        break
                    data += chunk
                s.close()
                ok = data.startswith(b"HTTP/1.1 200")
                if ok and path == "/status":
                    json.loads(data.partition(b"\r\n\r\n")[2])
                self.http_polls["ok" if ok else "fail"] += 1
            except (OSError, ValueError):
                self.http_polls["fail"] += 1

    def flood_loop(self):
        """FLOOD_LINES status lines in one go, every FLOOD_EVERY s, on a
        connection of their own; the replies are counted, not parsed."""
        line = b'{"cmd":"status"}\n'
        while not self.stop.wait(FLOOD_EVERY):
            t0 = time.time()
            try:
                s = driver.connect(self.ctl)
                s.settimeout(10.0)
                s.sendall(line * FLOOD_LINES)
                got = 0
                while got < FLOOD_LINES:
                    chunk = s.recv(1 << 20)
                    if not chunk:
                        break
                    got += chunk.count(b"\n")
                s.close()
                self.floods["sent"] += 1
                self.floods["lines"] += FLOOD_LINES
                self.floods["answered"] += got
                self.floods["slowest_s"] = max(self.floods["slowest_s"],
                                               round(time.time() - t0, 2))
            except OSError:
                self.floods["fail"] += 1

    def slowloris_loop(self):
        """SLOW_SOCKETS HTTP sockets dripping a request head, all along."""
        head = b"GET /status HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 400
        n_own = SLOW_SOCKETS // 10
        holders = [driver.Holders("127.0.0.2", self.http, SLOW_SOCKETS - n_own, head, 1.0),
                   driver.Holders("127.0.0.1", self.http, n_own, head, 1.0)]
        self.stop.wait()
        for h in holders:
            h.stop()
        self.slowloris = {"sockets": SLOW_SOCKETS,
                          "reopened": sum(h.reopened for h in holders) - SLOW_SOCKETS}

    def steady_loop(self, st):
        """One client on the binary listener, reading everything."""
        while not self.stop.is_set():
            try:
                s = socket.socket()
                # Room for the driver's own pauses (GIL, a loaded machine),
                # so that the bridge never sees a steady client as slow.
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
                s.settimeout(2.0)
                s.connect(("127.0.0.1", self.binary))
            except OSError:
                s.close()
                time.sleep(0.2)
                continue
            s.settimeout(1.0)
            buf = b""
            synced = True
            while synced and not self.stop.is_set():
                try:
                    chunk = s.recv(262144)
                except socket.timeout:
                    continue
                except OSError:
                    chunk = b""
                if not chunk:
                    st["disconnects"].append(round(self.now(), 1))
                    break
                buf += chunk
                at = 0
                while len(buf) - at >= driver.AXIS_HEADER:
                    tok, count = struct.unpack_from("<HxxxxH", buf, at)
                    end = at + driver.AXIS_HEADER + 4 * count
                    if tok != 0xDDFF or struct.unpack_from("<H", buf, at + 62)[0] != 0xEEFF:
                        st["bad"] += 1  # desynchronised: counted, then a new connection
                        synced = False
                        break
                    if len(buf) < end:
                        break
                    name = buf[at + 14:at + 46].split(b"\0")[0].decode("ascii", "replace")
                    idx = struct.unpack_from("<I", buf, at + 46)[0]
                    last = st["last"].get(name)
                    if last is not None and idx != (last + 1) & 0xFFFFFFFF:
                        st["steps"].append((round(self.now(), 3), name, last, idx))
                    st["last"][name] = idx
                    st["frames"] += 1
                    sec = int(self.now())
                    st["per_s"][sec] = st["per_s"].get(sec, 0) + 1
                    at = end
                buf = buf[at:]
            s.close()
            st["last"].clear()  # a new connection starts a new count

    def churn_loop(self):
        rnd = random.Random(9)
        sel = selectors.DefaultSelector()
        slots = []
        for i in range(self.a.clients):
            slots.append({"i": i, "sock": None, "mode": ("fast", "slow", "idle")[i % 3],
                          "port": self.text if i % 2 == 0 else self.binary, "until": 0.0,
                          "next_read": 0.0, "again": rnd.uniform(0, 2.0)})

        def close(sl, by_us):
            s = sl["sock"]
            if sl["mode"] == "fast":
                sel.unregister(s)
            if by_us and rnd.random() < 0.5:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                self.churn["rst"] += 1
            s.close()
            sl["sock"] = None
            self.churn["closed_by_us" if by_us else "closed_by_server"] += 1
            sl["again"] = time.time() + rnd.uniform(0.0, 0.2)

        def read(sl, n):
            try:
                data = sl["sock"].recv(n)
            except BlockingIOError:
                return
            except OSError:
                data = b""
            if not data:
                close(sl, False)
            else:
                self.churn["bytes"] += len(data)

        base = time.time()
        for sl in slots:
            sl["again"] += base
        while not self.stop.is_set():
            for key, _ in sel.select(0.02):
                sl = key.data
                if sl["sock"] is not None:
                    read(sl, 262144)
            now = time.time()
            for sl in slots:
                if sl["sock"] is None:
                    if now < sl["again"]:
                        continue
                    try:
                        s = socket.create_connection(("127.0.0.1", sl["port"]), 1.0)
                    except OSError:
                        self.churn["connect_fail"] += 1
                        sl["again"] = now + 0.5
                        continue
                    s.setblocking(False)
                    sl["sock"] = s
                    sl["until"] = now + rnd.uniform(0.2, 5.0)
                    sl["next_read"] = now
                    self.churn["connects"] += 1
                    if sl["mode"] == "fast":
                        sel.register(s, selectors.EVENT_READ, sl)
                elif now >= sl["until"]:
                    close(sl, True)
                elif sl["mode"] == "slow" and now >= sl["next_read"]:
                    sl["next_read"] = now + 0.1
                    read(sl, 512)
        for sl in slots:
            if sl["sock"] is not None:
                sl["sock"].close()

    # ---- the run -----------------------------------------------------------
    def soak(self):
        self.start()
        threads = [threading.Thread(target=f, daemon=True) for f in
                   (self.upstream_loop, self.monitor_loop, self.control_loop, self.http_loop,
                    self.churn_loop, self.flood_loop, self.slowloris_loop)]
        for i in range(3):
            st = {"id": i, "frames": 0, "steps": [], "last": {}, "disconnects": [], "bad": 0,
                  "per_s": {}}
            self.steady.append(st)
            threads.append(threading.Thread(target=self.steady_loop, args=(st,), daemon=True))
        for t in threads:
            t.start()
        end, show = self.t0 + self.a.seconds, 60.0
        while time.time() < end and not self.stop.is_set():
            time.sleep(0.5)
            if self.a.progress and self.now() >= show:
                show += 60.0
                print("soak: %4.0f s, RSS %s kB, cues %d/%d, steady frames %d" % (
                    self.now(), self.rss[-1][1] if self.rss else "?", self.cues["ok"],
                    self.cues["sent"], self.steady[0]["frames"]), flush=True)
        kb = driver.rss_kb(self.run.pid)
        if kb is not None:
            self.rss.append((round(self.now(), 1), kb))
        self.stop.set()
        for t in threads:
            t.join(10)
        self.alive()
        rc = None
        if self.crash is None:
            self.run.send_signal(signal.SIGTERM)
            try:
                rc = self.run.wait(15)
            except subprocess.TimeoutExpired:
                self.run.kill()
                rc = "hung on SIGTERM"
        return self.report(rc)

    def in_gap(self, t):
        return any(k - 0.5 <= t <= r + 5.0 for k, r in self.kills)

    def window_fps(self, st):
        """Output fps of a steady client in each whole 10 s window that
        touches no upstream gap (the first 10 s left out)."""
        out = []
        for w in range(10, int(self.now()) - 10, 10):
            if any(self.in_gap(t) for t in range(w, w + 11)):
                continue
            out.append(sum(st["per_s"].get(t, 0) for t in range(w, w + 10)) / 10.0)
        return out

    def report(self, rc):
        r1 = next((kb for t, kb in self.rss if t >= 60.0), None)
        r_end = self.rss[-1][1] if self.rss else None
        growth = r_end - r1 if r1 is not None and r_end is not None else None
        steady = []
        for st in self.steady:
            inside = [s for s in st["steps"] if self.in_gap(s[0])]
            outside = [s for s in st["steps"] if not self.in_gap(s[0])]
            lost_out = sum(max(0, (s[3] - s[2] - 1) & 0xFFFFFFFF) for s in outside)
            fps = self.window_fps(st)
            steady.append({"frames": st["frames"],
                           "fps_10s_min": min(fps, default=None),
                           "fps_10s_max": max(fps, default=None),
                           "index_steps_in_gaps": len(inside), "first_steps_in_gaps": inside[:5],
                           "index_steps_outside_gaps": len(outside),
                           "frames_lost_outside_gaps": lost_out, "first_steps_outside": outside[:5],
                           "disconnects": st["disconnects"], "bad_headers": st["bad"]})
        ls = self.last_status or {}
        up = ls.get("upstream", {})
        summary = {
            "seconds": round(self.now(), 1), "crash": self.crash, "exit_code": rc,
            "rss_kb": self.rss, "rss_1min_kb": r1, "rss_end_kb": r_end, "rss_growth_kb": growth,
            "rss_max_kb": max((kb for _, kb in self.rss), default=None),
            "upstream_restarts": len(self.kills),
            "bridge_upstream_reconnects": up.get("reconnects"),
            "bridge_frames_in": up.get("frames"), "bridge_frames_out": ls.get("frames_out"),
            "bridge_drops": ls.get("drops"), "bridge_disconnects": ls.get("disconnects"),
            "transitions": (ls.get("transitions") or [{}])[-1].get("seq", 0),
            "splice_failures": (ls.get("splice") or {}).get("failures"),
            "splice_mode": (ls.get("splice") or {}).get("mode"),
            "cues": self.cues, "first_cue_refusal": self.first_refusal,
            "avatar_rates": self.rates[:20],
            "control": self.ctl_polls, "http": self.http_polls,
            "control_floods": self.floods, "slowloris": self.slowloris,
            "churn": self.churn, "steady": steady,
        }
        # One output frame per input frame (DESIGN §6): 120 fps, +-5%.
        # The floods answered in full, and every HTTP poll served beside the
        # slowloris.
        ok = (self.crash is None and rc == 0 and growth is not None and growth < 1024 and
              self.http_polls["fail"] == 0 and self.floods["fail"] == 0 and
              self.floods["answered"] == self.floods["lines"] and
              all(s["frames_lost_outside_gaps"] == 0 and s["index_steps_outside_gaps"] == 0 and
                  not s["disconnects"] and s["frames"] > 0 and s["bad_headers"] == 0 and
                  s["fps_10s_min"] is not None and 114 <= s["fps_10s_min"] and
                  s["fps_10s_max"] <= 126 for s in steady))
        summary["pass"] = ok
        with open(os.path.join(self.a.out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=1)
        return summary


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--bin", required=True)
    p.add_argument("--root", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--seconds", type=float, default=600)
    p.add_argument("--clients", type=int, default=100)
    p.add_argument("--restart-every", type=float, default=30.0)
    p.add_argument("--progress", action="store_true")
    a = p.parse_args()
    os.makedirs(a.out, exist_ok=True)
    s = Soak(a)
    try:
        res = s.soak()
    finally:
        for proc in (getattr(s, "play", None), getattr(s, "run", None)):
            if proc and proc.poll() is None:
                proc.kill()
    print(json.dumps({k: v for k, v in res.items() if k != "rss_kb"}, indent=1))
    print("RSS samples (s, kB):", " ".join("%g:%d" % x for x in res["rss_kb"]))
    print("soak:", "PASS" if res["pass"] else "FAIL")
    return 0 if res["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
