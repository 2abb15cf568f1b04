"""Binary Axis Neuron frames out of a TCP byte stream, for the scripts in
tests/soak/ (a frame is a 64-byte header whose bytes 6..7 give the value
count, then 4 bytes per value), and the options those scripts share."""
import argparse
import os
import socket
import struct

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def parser(doc):
    """An option parser described by doc's first line, with --bin (the
    pnbridge binary: $PNB_BINARY, else build/pnbridge in the repository)."""
    p = argparse.ArgumentParser(description=doc.split("\n")[0])
    p.add_argument("--bin",
                   default=os.environ.get("PNB_BINARY", os.path.join(ROOT, "build", "pnbridge")))
    return p

HEADER = 64


def split_frames(buf):
    """The complete frames at the start of buf, and the bytes left over."""
    frames = []
    while len(buf) >= HEADER:
        size = HEADER + 4 * struct.unpack_from("<H", buf, 6)[0]
        if len(buf) < size:
            break
        frames.append(buf[:size])
        buf = buf[size:]
    return frames, buf


def count_frames(port, counter):
    """Connects to port and reads until EOF, adding one to counter[0] per
    complete frame."""
    s = socket.create_connection(("127.0.0.1", port), 5)
    buf = b""
    while True:
        d = s.recv(262144)
        if not d:
            return
        frames, buf = split_frames(buf + d)
        counter[0] += len(frames)
