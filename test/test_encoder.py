"""Counts to joint angle, unwrapping, velocity, and the frame watch (no ROS, no CAN)."""

import math

from hypothesis import given, strategies as st
from musculo_ros.core.encoder import (EncoderScaling, FrameWatch, LinkState,
                                      Unwrapper, VelocityEstimator)
from musculo_ros.core.errors import InvalidParameter
import pytest


@pytest.mark.parametrize('direction', [1, -1])
@pytest.mark.parametrize('offset', [0.0, -5.0 * math.pi / 18.0, 1.25])
def test_known_counts_give_the_expected_angle(direction, offset):
    scaling = EncoderScaling(4096, direction, offset)
    assert scaling.angle(0) == pytest.approx(offset)
    assert scaling.angle(1024) == pytest.approx(offset + direction * math.pi / 2.0)
    assert scaling.angle(-2048) == pytest.approx(offset - direction * math.pi)


def test_the_zero_offset_makes_the_counts_read_the_reference():
    scaling = EncoderScaling(16384, -1, 0.3)
    offset = scaling.offset_for(1234, -5.0 * math.pi / 18.0)
    zeroed = EncoderScaling(16384, -1, offset)
    assert zeroed.angle(1234) == pytest.approx(-5.0 * math.pi / 18.0, abs=1e-12)


@pytest.mark.parametrize('name, kwargs', [
    ('encoder.counts_per_revolution', {'counts_per_revolution': 0}),
    ('encoder.direction', {'counts_per_revolution': 10, 'direction': 0}),
    ('encoder.range_counts', {'counts_per_revolution': 10, 'range_counts': 1}),
])
def test_bad_scaling_names_the_parameter(name, kwargs):
    with pytest.raises(InvalidParameter) as error:
        EncoderScaling(**kwargs)
    assert error.value.parameter == name


def test_unwrapping_across_an_unsigned_16_bit_wrap():
    unwrap = Unwrapper(65536)
    raw = [65530, 65535, 3, 10, 65533, 65520]
    assert [unwrap(r) for r in raw] == [65530, 65535, 65539, 65546, 65533, 65520]


def test_unwrapping_across_a_signed_wrap():
    unwrap = Unwrapper(65536)  # I16: -32768 .. 32767
    raw = [32760, 32767, -32766, -32760, 32765]
    assert [unwrap(r) for r in raw] == [32760, 32767, 32770, 32776, 32765]


@given(st.lists(st.integers(-3000, 3000), min_size=1, max_size=200),
       st.integers(0, 2 ** 16 - 1))
def test_unwrapping_recovers_any_path_of_small_steps(steps, start):
    unwrap = Unwrapper(2 ** 16)
    true = start
    assert unwrap(start) == start
    for step in steps:
        true += step
        assert unwrap(true % 2 ** 16) == true


def test_no_range_means_no_unwrapping():
    unwrap = Unwrapper(0)
    assert [unwrap(r) for r in (5, 2 ** 31, -7)] == [5, 2 ** 31, -7]


def test_a_reboot_restarts_unwrapping_from_the_next_value():
    unwrap = Unwrapper(1000)
    assert unwrap(990) == 990 and unwrap(5) == 1005
    unwrap.reset()
    assert unwrap(5) == 5


@pytest.mark.parametrize('cutoff', [0.0, 20.0])
def test_the_velocity_of_a_constant_speed_sequence(cutoff):
    estimate = VelocityEstimator(cutoff)
    speed = 1.7  # rad/s
    velocities = [estimate(k * 0.002, -0.8 + speed * k * 0.002) for k in range(1000)]
    assert velocities[0] == 0.0
    assert velocities[-1] == pytest.approx(speed, rel=1e-9)


def test_the_filter_is_first_order_with_its_cut_off():
    # A step in speed: after one time constant 1/(2 pi f) the estimate is 1 - 1/e of the way.
    cutoff, dt = 5.0, 1e-4
    estimate = VelocityEstimator(cutoff)
    estimate(0.0, 0.0)
    tau = 1.0 / (2.0 * math.pi * cutoff)
    steps = round(tau / dt)
    for k in range(1, steps + 1):
        value = estimate(k * dt, k * dt * 1.0)
    assert value == pytest.approx(1.0 - math.exp(-1.0), rel=1e-3)


def test_jittered_receive_times_give_the_same_speed():
    estimate = VelocityEstimator(50.0)
    times = [0.0]
    for k in range(2000):
        times.append(times[-1] + (0.001 if k % 3 else 0.0025))
    values = [estimate(t, 0.4 * t) for t in times]
    assert values[-1] == pytest.approx(0.4, rel=1e-9)


def test_two_frames_at_the_same_time_change_nothing():
    estimate = VelocityEstimator(0.0)
    estimate(0.0, 0.0)
    assert estimate(0.01, 0.01) == pytest.approx(1.0)
    assert estimate(0.01, 5.0) == pytest.approx(1.0)


def test_the_frame_watch_times_out_and_recovers():
    watch = FrameWatch(timeout=0.5)
    assert watch.state(0.0) is LinkState.BUS_DOWN
    watch.bus_up = True
    assert watch.state(0.0) is LinkState.WAITING
    for k in range(200):
        watch.decoded(k * 0.01)
    assert watch.state(2.0) is LinkState.OK
    assert watch.rate(2.0) == pytest.approx(100.0, rel=0.02)
    assert watch.state(2.5) is LinkState.TIMEOUT
    assert watch.age(2.5) == pytest.approx(0.51)
    assert watch.rate(3.5) == 0.0
    watch.decoded(3.6)
    assert watch.state(3.6) is LinkState.OK
    assert watch.frames_decoded == 201


def test_a_centred_unwrapper_reads_a_first_u32_value_as_negative():
    unwrap = Unwrapper(2 ** 32, centred=True)
    assert unwrap(2 ** 32 - 5) == -5
    assert unwrap(3) == 3
    assert unwrap(2 ** 32 - 1) == -1
