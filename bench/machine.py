"""Describe the machine a benchmark ran on, and the CPU time its processes use."""

import datetime
import importlib.metadata
import os
import platform
import subprocess

# Distributions whose versions go with the figures: (key, names to try in order).
# rclpy comes as the PyPI wheel ros-jazzy-rclpy, pinned in requirements.txt, whose
# version is the wheel's (rclpy_wheel, the one the tables print); the rclpy
# metadata inside it carries the version rclpy's own package.xml gives (rclpy).
_VERSIONS = (('rclpy', ('rclpy', 'ros-rclpy', 'ros-jazzy-rclpy')),
             ('rclpy_wheel', ('ros-jazzy-rclpy',)),
             ('numpy', ('numpy',)),
             ('scipy', ('scipy',)))
_REPOSITORY = os.path.join(os.path.dirname(os.path.abspath(__file__)), '..')
# The results file and the page made from it are written by `make bench` itself: a
# change to them is no change of the source the figures come from.
_NOT_SOURCE = (':(exclude)bench/results.json', ':(exclude)docs/performance.md')
# Set to 1 to write bench/results.json from a tree with uncommitted changes anyway;
# the figures then say so (machine.uncommitted_changes) on docs/performance.md.
ALLOW_UNCOMMITTED = 'MUSCULO_ROS_BENCH_ALLOW_UNCOMMITTED'


def cpu_model():
    """Return the CPU model name from /proc/cpuinfo, or 'unknown CPU'."""
    try:
        with open('/proc/cpuinfo') as cpuinfo:
            return next(line.split(':', 1)[1].strip() for line in cpuinfo
                        if line.startswith('model name'))
    except (OSError, StopIteration):
        return 'unknown CPU'


def machine():
    """Return a one-line description of this machine."""
    return (f'nproc {len(os.sched_getaffinity(0))}, {cpu_model()}, '
            f'Python {platform.python_version()}')


def _version(names):
    for name in names:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            pass
    return None


def _rmw():
    try:
        from rclpy.utilities import get_rmw_implementation_identifier
        return get_rmw_implementation_identifier()
    except Exception:  # noqa: B902 - any failure only leaves the field empty
        return os.environ.get('RMW_IMPLEMENTATION')


def _git(*args):
    try:
        result = subprocess.run(['git', '-C', _REPOSITORY, *args], capture_output=True,
                                text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return result.stdout.strip() if result.returncode == 0 else None


def machine_info():
    """
    Return what the figures were measured on, as a dict for the results file.

    The machine (``nproc``: the CPUs this process may run on, the CPU model,
    the kernel), the software (Python, rclpy and its middleware, numpy,
    scipy) and the source tree (commit, and whether files differed from it).
    """
    info = {
        'nproc': len(os.sched_getaffinity(0)),
        'cpu_model': cpu_model(),
        'kernel': platform.release(),
        'python': platform.python_version(),
    }
    for key, names in _VERSIONS:
        info[key] = _version(names)
    info['rmw'] = _rmw()
    info['commit'] = _git('rev-parse', 'HEAD')
    info['uncommitted_changes'] = uncommitted_changes()
    info['uncommitted_changes_allowed'] = os.environ.get(ALLOW_UNCOMMITTED) == '1'
    return info


def uncommitted_changes():
    """
    Return the tracked files that differ from the commit (a list), or None without git.

    ``bench/results.json`` and ``docs/performance.md`` do not count: the
    benchmarks write the first one after another (and ``make bench`` the
    second), and the next must not take those figures for a change of the
    source.
    """
    changed = _git('diff', '--name-only', 'HEAD', '--', '.', *_NOT_SOURCE)
    return None if changed is None else changed.split()


def refuse_uncommitted_tree(what='bench/results.json'):
    """
    Exit with status 2 and one line if the source tree has uncommitted changes.

    Figures must name the commit they were measured on; with
    ``MUSCULO_ROS_BENCH_ALLOW_UNCOMMITTED=1`` they are written anyway and
    marked as coming from a tree with uncommitted changes.
    """
    changed = uncommitted_changes()
    if changed and os.environ.get(ALLOW_UNCOMMITTED) != '1':
        shown = ', '.join(changed[:5]) + (', ...' if len(changed) > 5 else '')
        raise SystemExit(f'bench: error: the tree has uncommitted changes ({shown}): commit '
                         f'them before writing {what}, or set {ALLOW_UNCOMMITTED}=1 to write '
                         'figures marked as coming from uncommitted changes')


def utc_now():
    """Return the current time as an ISO 8601 string in UTC, to the second."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')


def load_average():
    """Return the 1, 5 and 15 minute load averages, rounded to 0.01."""
    return [round(value, 2) for value in os.getloadavg()]


def cpu_seconds(pid):
    """Return the user + system CPU seconds used so far by process ``pid``, all threads."""
    with open(f'/proc/{pid}/stat') as stat:
        fields = stat.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def process_cpu_seconds():
    """
    Return ``{(pid, start time): CPU seconds}`` of every process now running.

    The CPU seconds are user + system time, all threads, with those of the
    children the process has reaped. Per-process times are exact (the
    scheduler's run time); ``/proc/stat``, sampled at the timer tick, is not
    for nodes that wake at a fixed rate: on a 2-core virtual machine it showed
    the machine all but idle while sim_rig alone used over half a core.
    """
    tick = os.sysconf('SC_CLK_TCK')
    found = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as stat:
                fields = stat.read().rsplit(')', 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        found[(int(entry), fields[19])] = sum(int(value) for value in fields[11:15]) / tick
    return found


def other_cpu_seconds(before, after, exclude):
    """
    Return the CPU seconds the processes not in ``exclude`` (pids) used between two snapshots.

    ``before`` and ``after`` are :func:`process_cpu_seconds` results; only
    processes running at both count (a short one that started and ended
    between them shows in its parent, once reaped).
    """
    return sum(after[key] - seconds for key, seconds in before.items()
               if key in after and key[0] not in exclude)


def claim_own_domain():
    """Give this benchmark a DDS domain no other run on the machine holds, unless one is set."""
    if 'ROS_DOMAIN_ID' not in os.environ:
        from musculo_ros.tools.domains import claim_domain
        os.environ['ROS_DOMAIN_ID'] = str(claim_domain())
    return int(os.environ['ROS_DOMAIN_ID'])
