#!/usr/bin/env python3
r"""Where a frame's time goes on its way through NATS, stage by stage.

Reads `perf script -F comm,pid,tid,cpu,time,event,trace` of a system-wide
`perf record -e raw_syscalls:sys_enter -e raw_syscalls:sys_exit` taken while
`pnbridge play` feeds bridge A (--publish), nats-server and bridge B
(--upstream nats://) serve a client, and follows each frame by its system
calls: play's write, A's read and its send to the server, the server's
read and its writev to B, B's recv and its write to the client.  Prints
the p50, p90 and p99 of each step in microseconds: A's and B's own steps
(read to write) are the bridges' work, the others are a wake-up each, and
the server's.

usage: nats_stages.py A_PID B_PID SERVER_PID PLAY_PID < perf-script.txt

For example, from the repository root:

  nats-server -a 127.0.0.1 -p 14555 &
  build/pnbridge play --port 14556 --loop --displacement on \
      ../shared/data/axis-neuron/goldnotch-take-120fps-nodisp.bvh &
  build/pnbridge run --upstream nats://127.0.0.1:14555/p --listen text:127.0.0.1:14557 \
      --control off --http off --model none --hold-ms 0 &            # B
  build/pnbridge run --upstream 127.0.0.1:14556 --listen off --control off --http off \
      --model none --publish nats://127.0.0.1:14555/p &                # A
  nc 127.0.0.1 14557 >/dev/null &
  perf record -e raw_syscalls:sys_enter -e raw_syscalls:sys_exit -a -o trace.data -- sleep 4
  perf script -i trace.data -F comm,pid,tid,cpu,time,event,trace | \
      tests/bench/nats_stages.py A_PID B_PID SERVER_PID PLAY_PID

Where a frame's calls were missed, it is paired with the next frame's, a
period late: read the steps between processes with that in mind.
"""
import re
import sys

LINE = re.compile(r'\s*\S+\s+(\d+)/\d+\s+\[\d+\]\s+([\d.]+):\s+raw_syscalls:sys_(enter|exit):\s+NR (\d+) (.*)')
STAGES = ['play write', 'A read', 'A send', 'server read', 'server writev', 'B recv', 'B write']
SYS_READ, SYS_WRITE, SYS_WRITEV, SYS_SENDTO, SYS_RECVFROM = 0, 1, 20, 44, 45
BIG = 1000  # a frame's bytes, not a ping or a timer's eventfd


def main():
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    a, b, srv, play = (int(x) for x in sys.argv[1:])
    frames = []

    def put(stage, t):
        # The oldest recent frame that has the step before and not this one.
        i = STAGES.index(stage)
        for f in frames[-4:]:
            if stage not in f and STAGES[i - 1] in f:
                f[stage] = t
                return

    for line in sys.stdin:
        m = LINE.match(line)
        if not m:
            continue
        pid, t, kind, nr, rest = int(m.group(1)), float(m.group(2)), m.group(3), int(m.group(4)), m.group(5)
        if kind == 'enter':
            args = rest.strip('()').split(', ')
            size = int(args[2], 16) if len(args) > 2 else 0
            if pid == play and nr == SYS_WRITE and size > BIG:
                frames.append({'play write': t})
            elif pid == a and nr == SYS_SENDTO and size > BIG:
                put('A send', t)
            elif pid == srv and nr == SYS_WRITEV:
                put('server writev', t)
            elif pid == b and nr == SYS_WRITE and size > BIG:
                put('B write', t)
        else:
            ret = int(rest.split('=')[1])
            if ret < BIG:
                continue
            if pid == a and nr == SYS_READ:
                put('A read', t)
            elif pid == srv and nr == SYS_READ:
                put('server read', t)
            elif pid == b and nr == SYS_RECVFROM:
                put('B recv', t)
    whole = [f for f in frames if len(f) == len(STAGES)]
    print(f'{len(frames)} frames, {len(whole)} followed through')
    if not whole:
        return

    def pct(v, q):
        v = sorted(v)
        return v[min(len(v) - 1, int(len(v) * q))]

    for i in range(1, len(STAGES)):
        d = [(f[STAGES[i]] - f[STAGES[i - 1]]) * 1e6 for f in whole]
        print(f'{STAGES[i - 1]:>14} -> {STAGES[i]:<14} p50 {pct(d, .5):7.0f}  p90 {pct(d, .9):7.0f}  '
              f'p99 {pct(d, .99):7.0f} us')


if __name__ == '__main__':
    main()
