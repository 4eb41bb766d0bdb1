"""The measures of a step on arrays: the 2 % settling time, the overshoot, the deviation."""

import math

from musculo_ros.core.step_measures import (deviation, overshoot, step_band,
                                            step_settling_time)
import numpy as np
import pytest


def test_step_settling_time_of_an_exponential_approach_is_tau_ln_50():
    tau, dt = 0.3, 1e-3
    t = np.arange(0.0, 3.0, dt)
    theta = 0.2 - 0.5 * np.exp(-t / tau)
    found = step_settling_time(t, theta, 0.2, 0.02 * 0.5)
    assert abs(found - tau * math.log(50.0)) <= dt


def test_step_settling_time_is_nan_when_the_record_ends_outside_the_band():
    t = np.linspace(0.0, 1.0, 101)
    assert math.isnan(step_settling_time(t, 0.2 - np.exp(-t), 0.2, 0.01))
    assert step_settling_time(t, np.full(101, 0.2), 0.2, 0.01) == 0.0


def test_overshoot_of_an_underdamped_response_is_its_first_peak():
    sigma, omega, amplitude = 1.5, 12.0, 0.4
    t = np.linspace(0.0, 3.0, 300001)
    theta = 0.1 - amplitude * np.exp(-sigma * t) * np.cos(omega * t)
    peak_time = (math.pi - math.atan(sigma / omega)) / omega
    expected = amplitude * math.exp(-sigma * peak_time) * omega / math.hypot(sigma, omega)
    assert overshoot(theta, 0.1, theta[0]) == pytest.approx(expected, rel=1e-6)
    # From above theta_d the overshoot is below it.
    mirrored = overshoot(0.2 - theta, 0.1, 0.1 + amplitude)
    assert mirrored == pytest.approx(expected, rel=1e-6)


def test_the_step_band_is_two_percent_of_the_step_either_way():
    assert step_band(0.2, -0.3) == pytest.approx(0.01)
    assert step_band(-0.3, 0.2) == pytest.approx(0.01)
    assert step_band(0.2, 0.2) == 0.0


def test_deviation_is_the_rms_and_the_largest_difference():
    rms, largest = deviation([0.0, 1.0, 2.0, 3.0], [0.0, 1.0, 2.0, 1.0])
    assert rms == pytest.approx(1.0)
    assert largest == pytest.approx(2.0)
