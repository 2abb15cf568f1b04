#!/usr/bin/env python3
"""Stand-ins for the third-party Axis peers of issue 22, for
tests/test_peers.sh: upstream servers that send what real ones send, and
clients that read the bridge as real ones do.  Checks print counts the way
tests/driver.py's do (see its docstring).

    python3 tests/peers.py SUBCOMMAND ARGS...
"""
import socket, struct, sys, threading, time

import driver
from driver import HOST, check, done


def take(path):
    """The motion lines of a BVH file as lists of value tokens, and its
    frame time."""
    return [l.split() for l in motion_lines(path)], frame_time(path)


def frame_time(path):
    """The Frame Time of a BVH file, seconds."""
    for l in open(path):
        if l.startswith("Frame Time:"):
            return float(l.split(":")[1])
    raise ValueError(path + " has no Frame Time")


def motion_lines(path):
    """The motion lines of a BVH file verbatim (trailing space cut)."""
    lines = open(path).read().splitlines()
    at = next(i for i, l in enumerate(lines) if l.startswith("Frame Time:"))
    return [l.rstrip() for l in lines[at + 1:] if l.strip()]


def f32(tok):
    """A decimal token as the float32 the bridge holds."""
    return struct.pack("<f", float(tok))


def at_rate(ft, end, fn):
    """Calls fn(k) for k = 0, 1, ... at one call per ft seconds (on an
    absolute schedule, so it does not drift) until time end."""
    t0 = time.time()
    k = 0
    while time.time() < end:
        fn(k)
        k += 1
        delay = t0 + k * ft - time.time()
        if delay > 0:
            time.sleep(delay)


def serve(port, seconds, conn_fn):
    """Accepts on HOST:port for seconds, each connection served by
    conn_fn(sock) on a thread of its own."""
    ls = socket.socket()
    ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    ls.bind((HOST, int(port)))
    ls.listen()
    ls.settimeout(0.2)
    end = time.time() + float(seconds)
    while time.time() < end:
        try:
            s, _ = ls.accept()
        except socket.timeout:
            continue
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        threading.Thread(target=lambda s=s: _guard(conn_fn, s, end), daemon=True).start()
    ls.close()


def _guard(fn, s, end):
    try:
        fn(s, end)
    except OSError:
        pass
    s.close()


def cmd_garbage_server(port, seconds):
    """garbage-server PORT SECONDS: answers every connection with an HTTP
    reply and binary noise, 64 bytes every 10 ms (bytes, never a frame)."""
    def conn(s, end):
        s.sendall(b"HTTP/1.1 200 OK\r\nServer: x\0\x01\xfe\r\n")
        while time.time() < end:
            s.sendall(bytes(range(1, 65)))
            time.sleep(0.01)
    serve(port, seconds, conn)


def cmd_nul_server(port, seconds, bvh):
    """nul-server PORT SECONDS BVH: the C text server widely used as an
    Axis stand-in: BVH's frames at its rate, each in three writes:
    "0 Avatarname \\0", the motion line verbatim, " ||\\r\\n\\0"."""
    _, ft = take(bvh)
    lines = motion_lines(bvh)
    def frame(s, k):
        s.send(b"0 Avatarname \0")
        s.send(lines[k % len(lines)].encode())
        s.send(b" ||\r\n\0")
    serve(port, seconds, lambda s, end: at_rate(ft, end, lambda k: frame(s, k)))


def cmd_mock_server(port, seconds, bvh):
    """mock-server PORT SECONDS BVH: the art installation's simulator:
    "mock_ID mock_name v1 ... ||\n" at the take's rate, with every tenth
    frame's first value spelled "nan" (a frame that must be dropped)."""
    _, ft = take(bvh)
    lines = motion_lines(bvh)
    def frame(s, k):
        line = lines[k % len(lines)]
        if k % 10 == 9:
            line = "nan" + line[line.index(" "):]
        s.send(b"mock_ID mock_name " + line.encode() + b" ||\n")
    serve(port, seconds, lambda s, end: at_rate(ft, end, lambda k: frame(s, k)))


def cmd_text_client(port, bvh, n):
    """text-client PORT BVH N: reads N frames from a text listener as a
    strict line reader does and checks each: CRLF-terminated, no NUL or
    other break inside, IDX 0, NAME Avatarname, and values that are the
    take's: each frame one of the take's, every value the same float32."""
    frames, _ = take(bvh)
    known = {tuple(f32(t) for t in fr) for fr in frames}
    c = driver.connect(int(port), wait=5)
    buf = b""
    got = bad_shape = bad_values = 0
    end = time.time() + 20
    while got < int(n) and time.time() < end:
        try:
            chunk = c.recv(65536)
        except socket.timeout:
            break
        if not chunk:
            break
        buf += chunk
        while b"\n" in buf and got < int(n):
            line, buf = buf.split(b"\n", 1)
            got += 1
            toks = line.decode("latin-1").split(" ")
            if (not line.endswith(b"||\r") or b"\0" in line or b"\r" in line[:-1]
                    or toks[0] != "0" or toks[1] != "Avatarname"):
                bad_shape += 1
            elif tuple(f32(t) for t in toks[2:-1]) not in known:
                bad_values += 1
    check(got == int(n), "text client got %d of %s frames" % (got, n))
    check(bad_shape == 0, "%d frames not a clean Axis line" % bad_shape)
    check(bad_values == 0, "%d frames with values other than the take's" % bad_values)
    done()


def cmd_recv_client(port, n, min_whole):
    """recv-client PORT N MIN_WHOLE: the Python binary client that takes
    each recv(1480) for one frame: N recvs, and the share of them that
    are exactly one whole binary frame (header signature, DataCount,
    length) must be at least MIN_WHOLE (0 to 1)."""
    c = driver.connect(int(port), wait=5)
    whole = got = 0
    while got < int(n):
        d = c.recv(1480)
        if not d:
            break
        got += 1
        if len(d) >= 64 and d[0:2] == b"\xff\xdd" and d[62:64] == b"\xff\xee":
            count = struct.unpack_from("<H", d, 6)[0]
            whole += len(d) == 64 + 4 * count
    share = whole / got if got else 0
    check(got == int(n), "recv client made %d of %s recvs" % (got, n))
    check(share >= float(min_whole), "%.3f of the recvs were one whole frame (want %s)"
          % (share, min_whole))
    done()


def cmd_udp_send(port, bvh, seconds, split):
    """udp-send PORT BVH SECONDS SPLIT: Axis's UDP broadcast of a text
    take to 127.0.0.1:PORT at its rate, "0 Avatarname v0 ... ||\r\n" per
    frame: in one datagram (SPLIT 0), or in two, the first 1024 bytes and
    the rest (SPLIT 1)."""
    _, ft = take(bvh)
    lines = motion_lines(bvh)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    def frame(k):
        d = b"0 Avatarname " + lines[k % len(lines)].encode() + b" ||\r\n"
        if split == "1" and len(d) > 1024:
            s.sendto(d[:1024], (HOST, int(port)))
            s.sendto(d[1024:], (HOST, int(port)))
        else:
            s.sendto(d, (HOST, int(port)))
    at_rate(ft, time.time() + float(seconds), frame)


def cmd_udp_recv(port, bvh, kind, n, ready):
    """udp-recv PORT BVH KIND N READY: binds 127.0.0.1:PORT (then creates
    the file READY) and checks N datagrams from the bridge: each exactly
    one frame of KIND (text or binary), its values one of the take's
    frames, every value the same float32."""
    frames, _ = take(bvh)
    known = {tuple(f32(t) for t in fr) for fr in frames}
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((HOST, int(port)))
    s.settimeout(10)
    open(ready, "w").close()
    got = bad = 0
    while got < int(n):
        try:
            d = s.recv(65536)
        except socket.timeout:
            break
        got += 1
        if kind == "text":
            toks = d.decode("latin-1").split(" ")
            ok = (d.endswith(b" ||\r\n") and d.count(b"\n") == 1 and toks[:2] == ["0", "Avatarname"]
                  and tuple(f32(t) for t in toks[2:-1]) in known)
        else:
            count = struct.unpack_from("<H", d, 6)[0] if len(d) >= 64 else 0
            ok = (len(d) == 64 + 4 * count and d[0:2] == b"\xff\xdd" and d[62:64] == b"\xff\xee"
                  and tuple(d[64 + 4 * i:68 + 4 * i] for i in range(count)) in known)
        bad += not ok
    check(got == int(n), "udp %s: %d of %s datagrams" % (kind, got, n))
    check(bad == 0, "udp %s: %d datagrams not one frame of the take" % (kind, bad))
    done()


COMMANDS = {name[4:].replace("_", "-"): f for name, f in sorted(globals().items())
            if name.startswith("cmd_")}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        sys.exit("usage: python3 tests/peers.py " + "|".join(COMMANDS) + " ARGS...")
    COMMANDS[sys.argv[1]](*sys.argv[2:])
