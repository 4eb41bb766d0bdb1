"""Describe the machine a benchmark ran on, for the figures it prints."""

import os
import platform


def machine():
    """Return a one-line description of this machine."""
    model = 'unknown CPU'
    try:
        with open('/proc/cpuinfo') as cpuinfo:
            model = next(line.split(':', 1)[1].strip() for line in cpuinfo
                         if line.startswith('model name'))
    except (OSError, StopIteration):
        pass
    return (f'nproc {len(os.sched_getaffinity(0))}, {model}, '
            f'Python {platform.python_version()}')
