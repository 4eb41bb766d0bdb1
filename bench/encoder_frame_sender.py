"""
Send CiA 406 TPDO1 frames at a fixed rate over python-can, as a busy encoder would.

    python bench/encoder_frame_sender.py --channel 239.74.163.x --port N --rate 9000
                                         --duration 60 --times FILE

The sender process of ``bench/bench_encoder_driver.py``: no ROS, only
python-can. Frame k (k = 0, 1, ...) is due at t0 + k / rate on
``time.perf_counter``; the loop sleeps until shortly before the next
frame is due (timer slack set to 1 ns) and busy-waits the rest, and a
frame that is late goes out at once, so that the mean rate holds. Frame
k carries nothing but its position counts, ``--first-counts`` + k, as a
4-byte little-endian U32 on COB-ID 0x180 + node id. The system-clock
time (``time.time()``) just before each send is written, in order, to
``--times`` (float64, NumPy ``.npy``); the counts of frame k are implied
by k. A summary (frames sent, span, lateness, CPU) goes to stdout as one
line of JSON.
"""

import argparse
import ctypes
import json
import os
import sys
import time

import can
import numpy as np

PR_SET_TIMERSLACK = 29
# Sleep until this long before a frame is due, then busy-wait (s): a sleep
# overshoots by about 8 us on a 1 ns timer slack.
SPIN = 25e-6
TPDO1_BASE = 0x180


def tighten_timer_slack():
    """Ask the kernel to wake this thread on time (1 ns slack instead of 50 us)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def send_frames(bus, cob_id, rate, count, first_counts):
    """Send ``count`` frames at ``rate``; return (send times, lateness s, t0, t_end)."""
    period = 1.0 / rate
    times = np.empty(count)
    lateness = np.empty(count)
    message = can.Message(arbitration_id=cob_id, is_extended_id=False, dlc=4)
    clock, wall, sleep, send = time.perf_counter, time.time, time.sleep, bus.send
    start = clock() + 0.01
    for k in range(count):
        due = start + k * period
        remaining = due - clock()
        if remaining > SPIN:
            sleep(remaining - SPIN)
        while clock() < due:
            pass
        message.data = bytearray((first_counts + k).to_bytes(4, 'little'))
        lateness[k] = clock() - due
        times[k] = wall()
        send(message)
    return times, lateness, start, clock()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--channel', required=True, help='IPv4 multicast group')
    parser.add_argument('--port', type=int, required=True)
    parser.add_argument('--rate', type=float, default=9000.0, help='frames/s (default 9000)')
    parser.add_argument('--duration', type=float, default=60.0, help='s (default 60)')
    parser.add_argument('--node-id', type=int, default=1)
    parser.add_argument('--first-counts', type=int, default=1)
    parser.add_argument('--times', required=True, help='where the send times go (.npy)')
    args = parser.parse_args(argv)
    tighten_timer_slack()
    count = int(round(args.rate * args.duration))
    bus = can.Bus(interface='udp_multicast', channel=args.channel, port=args.port,
                  hop_limit=0, fd=False)
    cpu = time.process_time()
    try:
        times, lateness, start, end = send_frames(bus, TPDO1_BASE + args.node_id, args.rate,
                                                  count, args.first_counts)
    finally:
        bus.shutdown()
    cpu = time.process_time() - cpu
    np.save(args.times, times)
    span = end - start
    late = np.sort(lateness)
    print(json.dumps({
        'frames_sent': count, 'first_counts': args.first_counts,
        'span_s': span, 'rate_hz': (count - 1) / (times[-1] - times[0]) if count > 1 else None,
        'lateness_p50_us': float(late[len(late) // 2] * 1e6),
        'lateness_p99_us': float(late[int(len(late) * 0.99)] * 1e6),
        'lateness_max_us': float(late[-1] * 1e6),
        'cpu_percent_of_core': 100.0 * cpu / span, 'pid': os.getpid(),
    }), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
