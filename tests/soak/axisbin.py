"""Binary Axis Neuron frames out of a TCP byte stream, for the scripts in
tests/soak/ (a frame is a 64-byte header whose bytes 6..7 give the value
count, then 4 bytes per value)."""
import socket
import struct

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
