#!/usr/bin/env python3
"""A TCP relay that holds every chunk DELAY_MS before passing it on, each
way: a server far away, for tests/test_nats.c.

    python3 tests/delay_proxy.py LISTEN_PORT TARGET_PORT DELAY_MS

Both ports are on 127.0.0.1.  It says "delay_proxy: listening" on stderr
once it accepts, and runs until killed."""
import collections, socket, sys, threading, time


def pipe(src, dst, delay):
    """Reads src and writes each chunk to dst delay seconds after it came."""
    due = collections.deque()
    cv = threading.Condition()

    def writer():
        while True:
            with cv:
                while not due:
                    cv.wait()
                t, data = due.popleft()
            wait = t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            if data is None:
                break
            try:
                dst.sendall(data)
            except OSError:
                break
        try:
            dst.shutdown(socket.SHUT_WR)
        except OSError:
            pass

    threading.Thread(target=writer, daemon=True).start()
    while True:
        try:
            data = src.recv(65536)
        except OSError:
            data = b""
        with cv:
            due.append((time.monotonic() + delay, data or None))
            cv.notify()
        if not data:
            break


def serve(client, target, delay):
    try:
        server = socket.create_connection(("127.0.0.1", target))
    except OSError:
        client.close()
        return
    threading.Thread(target=pipe, args=(client, server, delay), daemon=True).start()
    pipe(server, client, delay)


def main():
    listen, target, delay = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3]) / 1000.0
    ls = socket.socket()
    ls.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    ls.bind(("127.0.0.1", listen))
    ls.listen(16)
    sys.stderr.write("delay_proxy: listening\n")
    sys.stderr.flush()
    while True:
        c, _ = ls.accept()
        threading.Thread(target=serve, args=(c, target, delay), daemon=True).start()


if __name__ == "__main__":
    main()
