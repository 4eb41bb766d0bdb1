"""
Time the vectorised model and the stability report; print the figures.

    python bench/bench_model.py

Run inside the install tree (``make bench`` does). Figures are the best of
several repetitions, in wall-clock time, on this machine.
"""

import os
import subprocess
import sys
import time

from machine import machine
from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.model import internal_force, stiffness
from musculo_ros.core.stability import analyse
from musculo_ros.tools.closed_loop import executable_path
import numpy as np


def best_of(repeats, function):
    """Return the shortest of ``repeats`` timings of ``function()`` in seconds."""
    timings = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        timings.append(time.perf_counter() - start)
    return min(timings)


def main():
    config = config_from_parameters({})
    theta = np.linspace(-np.pi / 4, np.pi, 1_000_000)
    forces = internal_force(config.geometry, config.theta_d, 7.84)
    jac = best_of(5, lambda: config.geometry.moment_arms(theta))
    curvature = best_of(5, lambda: stiffness(config.geometry, theta, forces))
    both = best_of(5, lambda: config.geometry.segment_length_derivatives(theta))
    analysis = best_of(20, lambda: analyse(config))
    params = os.path.join(os.path.dirname(__file__), '..', 'config', 'paper_rig_stable.yaml')
    report = best_of(5, lambda: subprocess.run(
        [executable_path('stability_report'), '--params-file', params, '--json'],
        check=True, capture_output=True))
    print(f'machine: {machine()}')
    print(f'J(theta) on 10^6 angles            {jac * 1e3:8.1f} ms')
    print(f"P''(theta) on 10^6 angles          {curvature * 1e3:8.1f} ms")
    print(f'q, dq, d2q (4 segments) on 10^6     {both * 1e3:8.1f} ms')
    print(f'analyse() one case, with stable set {analysis * 1e3:8.1f} ms')
    print(f'stability_report process, end to end {report * 1e3:7.1f} ms')
    return 0


if __name__ == '__main__':
    sys.exit(main())
