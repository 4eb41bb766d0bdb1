"""
What the recorder's flush every second costs: bag size and time per message, at 1 kHz.

    python bench/bench_recorder_flush.py [--seconds 60] [--repeats 3]

Run inside the install tree. Writes ``--seconds`` of joint states at 1 kHz
(a real ``sensor_msgs/msg/JointState`` of one joint, as sim_rig sends it)
with :class:`musculo_ros.bag.writer.BagWriter`, on the writer's own
clock advanced 1 ms per message (so that the flushes come as at 1 kHz,
without waiting for them), into each storage:

- **flushed**: the recorder's setting, every ``FLUSH_PERIOD`` (1 s): an mcap
  chunk a second, a sqlite3 commit a second;
- **unflushed**: as rosbags alone writes, 1 MiB mcap chunks and one sqlite3
  transaction committed at the close.

Prints, best of ``--repeats``, the CPU time (process time) and the wall
time per message, the close, and the size of the bag; and the machine.
The bags are written under a temporary directory, then removed.
"""

import argparse
import math
import pathlib
import shutil
import tempfile
import time

from machine import load_average, machine
from musculo_ros.bag.format import Storage
from musculo_ros.bag.writer import BagWriter, FLUSH_PERIOD
import numpy as np
from rosbags.typesys import get_typestore, Stores

RATE = 1000.0  # Hz


def joint_state(typestore, k):
    """Return the CDR bytes of the ``k``-th joint state of a 1 kHz stream."""
    types = typestore.types
    seconds, fraction = divmod(k, int(RATE))
    stamp = types['builtin_interfaces/msg/Time'](sec=seconds, nanosec=int(fraction * 1e9 / RATE))
    message = types['sensor_msgs/msg/JointState'](
        header=types['std_msgs/msg/Header'](stamp=stamp, frame_id=''), name=['joint1'],
        position=np.array([0.1 + 1e-3 * k]), velocity=np.array([0.5]),
        effort=np.array([-0.01]))
    return typestore.serialize_cdr(message, 'sensor_msgs/msg/JointState')


def one_run(directory, storage, flush_period, payloads):
    """Write the CDR ``payloads``; return (CPU s/message, wall s/message, close s, bag bytes)."""
    messages = len(payloads)
    ticks = iter(range(messages + 10))
    bag = BagWriter(directory / 'bag', storage, flush_period=flush_period,
                    clock=lambda: next(ticks) / RATE)
    bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    cpu, wall = time.process_time(), time.perf_counter()
    for k, data in enumerate(payloads):
        bag.write('/joint_states', 10**9 + int(k * 1e9 / RATE), data)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    closing = time.perf_counter()
    bag.close()
    closing = time.perf_counter() - closing
    size = sum(path.stat().st_size for path in (directory / 'bag').iterdir())
    shutil.rmtree(directory / 'bag')
    return cpu / messages, wall / messages, closing, size


def main():
    """Run the comparison and print it."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--repeats', type=int, default=3)
    options = parser.parse_args()
    messages = int(options.seconds * RATE)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    payloads = [joint_state(typestore, k) for k in range(messages)]
    print(f'{machine()}; load average {load_average()}')
    print(f'{options.seconds:g} s at {RATE:g} Hz ({messages} joint states of '
          f'{len(payloads[0])} B), best of {options.repeats}')
    with tempfile.TemporaryDirectory() as temporary:
        directory = pathlib.Path(temporary)
        for storage in Storage:
            for name, period in (('flushed', FLUSH_PERIOD), ('unflushed', math.inf)):
                runs = [one_run(directory, storage, period, payloads)
                        for _ in range(options.repeats)]
                cpu = min(run[0] for run in runs)
                wall = min(run[1] for run in runs)
                closing = min(run[2] for run in runs)
                size = runs[0][3]
                print(f'{storage.value:8} {name:10} CPU {1e6 * cpu:5.1f} us/message, '
                      f'wall {1e6 * wall:5.1f} us/message, close {1e3 * closing:6.1f} ms, '
                      f'bag {size / 2**20:6.2f} MiB ({size / messages:.1f} B/message)')


if __name__ == '__main__':
    main()
