"""
Stopping a node on SIGINT or SIGTERM, at any moment of its life.

Imports nothing heavy, so that :func:`install` runs before rclpy, numpy
and scipy load. The rules:

- before the node has started ROS (:func:`ros_started`), a signal ends
  the process at once with status 0: there is nothing to tear down;
- after it, a signal sets :data:`STOP`, and the spin loop ends between
  callbacks (rclpy's own handler would shut the context down in the
  middle of whatever the executor is doing);
- a node still running :data:`GRACE` seconds after the first signal (a
  callback stuck, a middleware teardown that hangs) prints every thread's
  stack and exits with status 1, and a second signal ends it at once.

A thread woken through :func:`signal.set_wakeup_fd` does this, so it
works even while the main thread is busy in C code that releases the
interpreter lock (a sleep, a wait, I/O), where a Python signal handler
would wait. C code that holds the lock throughout stops every thread, this
one too: only SIGKILL ends such a process.
"""

import faulthandler
import os
import signal
import socket
import sys
import threading

# Set by SIGINT or SIGTERM: the node should stop.
STOP = threading.Event()
# Seconds between the first stop request and a forced exit.
GRACE = 1.5
FORCED_EXIT = 1
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_ros_started = threading.Event()
_finished = threading.Event()
_installed = False


def install():
    """
    Take over SIGINT and SIGTERM as above; ``kill -USR1 <pid>`` dumps the stacks.

    Also unblocks both signals: a harness may start a node with them
    blocked, so that a signal sent before this point waits here rather
    than meeting Python's default behaviour.
    """
    global _installed
    if _installed:
        return
    _installed = True
    reader, writer = socket.socketpair()
    writer.setblocking(False)
    signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
    for number in _SIGNALS:
        # The C handler writes the signal number to the wakeup socket; the
        # Python one has nothing left to do.
        signal.signal(number, _ignore_in_python)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    threading.Thread(target=_watch, args=(reader, writer), name='musculo_ros-stop',
                     daemon=True).start()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def install_for_tool():
    """
    For a command-line tool: SIGINT or SIGTERM ends it at once, with 128 + the signal.

    Quietly, at any moment before the tool takes the signals over itself
    (the demo does, once it starts nodes, so that it can stop them first).
    """
    for number in _SIGNALS:
        signal.signal(number, _exit_for_signal)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def _exit_for_signal(number, _frame):
    os._exit(128 + number)


def ros_started():
    """Say that ROS is up: from now on a signal asks for a clean stop."""
    _ros_started.set()


def requested():
    """Return whether a stop was requested."""
    return STOP.is_set()


def settled(status):
    """
    Return the exit status ``status``, now that nothing may change it.

    Ignores SIGINT and SIGTERM for the rest of the process: the work is
    done, and a signal in the interpreter's own finalisation (which gives
    Python's handlers back to the default, but leaves an ignored signal
    ignored) would otherwise turn a finished run into one killed by it.
    """
    for number in _SIGNALS:
        signal.signal(number, signal.SIG_IGN)
    return status


def finished():
    """Say that the node has shut down: no forced exit."""
    _finished.set()


def _ignore_in_python(_number, _frame):
    pass


def _watch(reader, _writer):
    received = 0
    while True:
        data = reader.recv(64)
        for number in data:
            if number not in _SIGNALS:
                continue
            received += 1
            name = signal.Signals(number).name
            if not _ros_started.is_set():
                os._exit(0)
            if received > 1:
                os.write(2, f'second {name}: exiting now\n'.encode())
                os._exit(FORCED_EXIT)
            STOP.set()
            threading.Thread(target=_force_exit_later, args=(name,), daemon=True).start()


def _force_exit_later(name):
    if _finished.wait(GRACE):
        return
    sys.stderr.write(f'still running {GRACE:g} s after {name}; stacks follow, exiting\n')
    sys.stderr.flush()
    faulthandler.dump_traceback(all_threads=True)
    os._exit(FORCED_EXIT)
