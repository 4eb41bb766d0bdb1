"""What a bag of a run holds: its events in the order received, and the joint states' clock."""

from musculo_ros.core.recorded_run import Recording, sample_at
import numpy as np
import pytest


def test_messages_received_at_one_instant_keep_the_bags_order():
    # A recorder on use_sim_time stamps all it hears before the first /clock 0.
    t = np.array([0.0, 0.01, 0.02])
    recording = Recording(t, np.zeros(3), np.zeros(3), np.full(3, np.nan),
                          np.array([0.0, 0.0, 0.02]), np.array([0.0]), np.array([[1.0, 2.0]]),
                          np.array([0.0]), np.array([0.1]),
                          joint_order=np.array([1, 3, 4]), setpoint_order=np.array([2]),
                          theta_d_order=np.array([0]))
    kinds = [type(e).__name__ for e in recording.events()]
    assert kinds == ['Target', 'Joint', 'Setpoint', 'Joint', 'Joint']
    # Where the bag's order is not known, joint states come first at one instant.
    recording.joint_order = None
    kinds = [type(e).__name__ for e in recording.events()]
    assert kinds == ['Joint', 'Joint', 'Setpoint', 'Target', 'Joint']


def test_a_sample_without_effort_has_none():
    recording = Recording(np.array([0.0, 0.1]), np.array([0.1, 0.2]), np.array([1.0, 2.0]),
                          np.array([np.nan, 0.5]), np.array([0.0, 0.1]), np.zeros(0),
                          np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    assert sample_at(recording, 0).effort is None
    assert (sample_at(recording, 1).t, sample_at(recording, 1).theta,
            sample_at(recording, 1).omega, sample_at(recording, 1).effort) == (0.1, 0.2, 2.0, 0.5)
    assert not Recording(np.zeros(1), np.zeros(1), np.zeros(1), np.full(1, np.nan), np.zeros(1),
                         np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0)).has_effort
    assert recording.has_effort


def test_setpoints_go_on_the_joint_clock_through_receive_times():
    times = np.arange(0.0, 2.0, 0.01)
    n = len(times)
    # The recorder's clock, far from the stamps'.
    recording = Recording(times, np.zeros(n), np.zeros(n), np.full(n, np.nan), times + 1000.0,
                          np.zeros(0), np.zeros((0, 2)), np.zeros(0), np.zeros(0))
    placed = recording.on_joint_clock(np.array([1000.5, 1000.505, 1003.0]))
    assert placed[0] == pytest.approx(0.5)
    assert placed[1] == pytest.approx(0.51)
    assert placed[2] == pytest.approx(times[-1] + 1003.0 - (times[-1] + 1000.0))
