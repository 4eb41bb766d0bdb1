"""The commander's setpoint schedule, without ROS."""

from musculo_ros.core.ramp import Ramp
import numpy as np


def test_a_step_is_the_target_at_once():
    ramp = Ramp([0.0, 0.0], [7.84, 7.03], 0.0)
    assert np.array_equal(ramp.at(5.0), [7.84, 7.03])


def test_ramp_up_from_limp_never_publishes_zero():
    ramp = Ramp([0.0, 0.0], [7.84, 7.03], 2.0, lead=0.02)
    first = ramp.at(10.0)  # the clock may start anywhere
    assert np.all(first > 0.0)
    assert np.allclose(first, np.array([7.84, 7.03]) * 0.01)
    assert np.allclose(ramp.at(11.0 - 0.02), np.array([7.84, 7.03]) * 0.5)
    assert np.array_equal(ramp.at(13.0), [7.84, 7.03])


def test_replanning_blends_between_two_balanced_setpoints():
    ramp = Ramp([7.84, 7.03], [7.84, 6.0], 1.0)
    ramp.at(0.0)
    assert np.allclose(ramp.at(0.5), [7.84, 6.515])
