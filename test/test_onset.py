"""Where a run starts: the onset of a command, the departure of a release, without ROS."""

import math
import uuid

import can
from conftest import DEADLINE, wait_until
from musculo_ros.can import cia406
from musculo_ros.can.protocols import Cia406Protocol, Position
from musculo_ros.can.sim_encoder import counts_of, SimulatedEncoder
from musculo_ros.core.convergence import ConvergenceTracker
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.encoder import EncoderScaling, Unwrapper, VelocityEstimator
from musculo_ros.core.model import internal_force, joint_torque
from musculo_ros.core.onset import (
    JointSample, mid_count, missing_samples, Onset, OnsetDetector, release_bracket,
    release_instant, resolution_warning, SettlingFrom, shows_tensions)
from musculo_ros.core.stability import analyse
import numpy as np
import pytest

# A period exactly representable in binary: stamps k * PERIOD and their
# differences are exact, so "two periods" is exactly two periods.
PERIOD = 1.0 / 64.0
# One count of a 14-bit encoder (rad), the hardware path's.
COUNT = 2.0 * math.pi / 16384


def loaded_stream(config, old, new, switch_at, count, theta=None):
    """Joint states k = 0..count-1 at a fixed angle away from theta_d; tensions new from k."""
    theta = config.theta_d - 0.1 if theta is None else theta
    samples = []
    for k in range(count):
        tensions = new if k >= switch_at else old
        samples.append(JointSample(k * PERIOD, theta, 0.0,
                                   float(joint_torque(config.geometry, theta, tensions))))
    return samples


def detector_for(config, tolerance=1e-6, **options):
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    detector = OnsetDetector(tolerance, **options)
    detector.arm(config.geometry, forces)
    return detector, forces


def feed(detector, samples):
    onsets = []
    for sample in samples:
        detector.record(sample)
        onset = detector.observe(sample)
        if onset is not None:
            onsets.append(onset)
    return onsets


# --- shows_tensions: the one rule ---------------------------------------------------

def test_shows_tensions_is_the_per_sample_rule_on_random_states(paper_config):
    config = paper_config('paper_rig_stable')
    geometry, tolerance = config.geometry, 1e-3
    generator = np.random.default_rng(16)
    for _ in range(50):
        armed = [generator.uniform(0.0, 20.0, 2) for _ in range(generator.integers(1, 4))]
        theta = generator.uniform(config.dynamics.theta_min, config.dynamics.theta_max, 40)
        # Efforts near one of the armed torques, a clear share of a tolerance
        # inside or outside it (a difference at rounding of the tolerance
        # itself may be told either way by two code paths).
        pick = generator.integers(0, len(armed), len(theta))
        shares = generator.choice([-3.0, -1.2, -0.9, -0.3, 0.0, 0.5, 0.95, 1.05, 2.0],
                                  len(theta)) + generator.uniform(-0.02, 0.02, len(theta))
        effort = np.array([float(joint_torque(geometry, th, armed[j])) for th, j in
                           zip(theta, pick)]) + shares * tolerance
        effort[generator.random(len(theta)) < 0.1] = np.nan  # no effort reported
        rule = [not math.isnan(e) and any(
            abs(e - float(joint_torque(geometry, th, f))) <= tolerance for f in armed)
            for th, e in zip(theta, effort)]
        assert shows_tensions(geometry, theta, effort, armed, tolerance).tolist() == rule
        for th, e, expected in zip(theta[:5], effort[:5], rule[:5]):  # and one at a time
            assert bool(shows_tensions(geometry, th, e, armed, tolerance)) == expected


def test_shows_tensions_takes_the_tensions_as_rows(paper_config):
    config = paper_config('paper_rig_stable')
    schedule = np.array([[7.84, 7.0], [3.0, 2.5]])
    theta = np.array([0.1, 0.2])
    effort = np.array([float(joint_torque(config.geometry, 0.1, schedule[1])), 5.0])
    shows = shows_tensions(config.geometry, theta, effort, schedule, 1e-6)
    assert shows.tolist() == [True, False]


# --- the onset of a command ---------------------------------------------------------

def test_the_onset_is_the_first_sample_showing_the_new_tensions(paper_config):
    config = paper_config('paper_sim_stable')
    detector, forces = detector_for(config)
    samples = loaded_stream(config, [0.0, 0.0], forces, 30, 60)
    assert abs(samples[29].effort - samples[30].effort) > 1e-3  # the step shows in the effort
    onsets = feed(detector, samples)
    assert onsets == [Onset(samples[30], SettlingFrom.COMMAND)]  # found once, not again
    assert detector.onset.witnessed
    assert detector.onset.settling_from is SettlingFrom.COMMAND
    assert detector.onset.replay == ()


def test_the_step_from_other_tensions_shows_too(paper_config):
    config = paper_config('paper_sim_stable')
    detector, forces = detector_for(config)
    old = internal_force(config.geometry, config.theta_d + 0.1, 7.84)
    onsets = feed(detector, loaded_stream(config, old, forces, 25, 40))
    assert [(o.sample.t, o.settling_from) for o in onsets] == [(25 * PERIOD,
                                                               SettlingFrom.COMMAND)]


@pytest.mark.parametrize('lost, origin', [(0, SettlingFrom.COMMAND), (1, SettlingFrom.COMMAND),
                                          (2, SettlingFrom.AFTER_LOSS),
                                          (10, SettlingFrom.AFTER_LOSS)])
def test_more_than_two_periods_at_the_step_are_lost_samples(paper_config, lost, origin):
    config = paper_config('paper_sim_stable')
    detector, forces = detector_for(config)
    samples = loaded_stream(config, [0.0, 0.0], forces, 30, 80)
    kept = samples[:30] + samples[30 + lost:]
    onsets = feed(detector, kept)
    assert onsets == [Onset(samples[30 + lost], origin)]
    assert onsets[0].witnessed == (origin is SettlingFrom.COMMAND)


def test_a_stream_that_begins_loaded_is_timed_from_its_first_sample(paper_config):
    config = paper_config('paper_sim_stable')
    detector, forces = detector_for(config)
    samples = loaded_stream(config, forces, forces, 0, 10)
    assert feed(detector, samples) == [Onset(samples[0], SettlingFrom.FIRST_SAMPLE)]
    assert not detector.onset.witnessed


def test_an_effort_within_tolerance_shows_the_command(paper_config):
    config = paper_config('paper_sim_stable')
    detector, forces = detector_for(config, tolerance=1e-3)
    theta = config.theta_d - 0.1
    expected = float(joint_torque(config.geometry, theta, forces))
    samples = [JointSample(0.0, theta, 0.0, expected + 2e-3),
               JointSample(PERIOD, theta, 0.0, expected - 1.5e-3),
               JointSample(2 * PERIOD, theta, 0.0, expected + 0.9e-3)]
    assert feed(detector, samples) == [Onset(samples[2], SettlingFrom.COMMAND)]


def test_nothing_is_an_onset_before_the_detector_is_armed(paper_config):
    config = paper_config('paper_sim_stable')
    detector = OnsetDetector(1e-6)
    assert feed(detector, loaded_stream(config, [0.0, 0.0], [7.84, 7.0], 2, 5)) == []


def test_arming_replays_from_the_last_sample_before_the_command(paper_config):
    config = paper_config('paper_sim_stable')
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    detector = OnsetDetector(1e-6)
    samples = loaded_stream(config, [0.0, 0.0], forces, 30, 45)
    for sample in samples:  # the rig took the command before the monitor heard it
        detector.record(sample)
        assert detector.observe(sample) is None
    replay = detector.arm(config.geometry, forces)
    assert replay == samples[29:]
    onsets = [onset for onset in map(detector.observe, replay) if onset is not None]
    assert onsets == [Onset(samples[30], SettlingFrom.COMMAND)]


def test_arming_without_a_sample_before_replays_the_last_one(paper_config):
    config = paper_config('paper_sim_stable')
    forces = internal_force(config.geometry, config.theta_d, config.control.muscle1_tension)
    detector = OnsetDetector(1e-6)
    assert detector.arm(config.geometry, forces) == []
    samples = loaded_stream(config, forces, forces, 0, 8)
    for sample in samples:
        detector.record(sample)
    assert detector.arm(config.geometry, forces) == samples[-1:]
    detector.clear()
    assert detector.arm(config.geometry, forces) == []


def test_rearming_looks_for_the_onset_again(paper_config):
    config = paper_config('paper_sim_stable')
    detector, forces = detector_for(config)
    samples = loaded_stream(config, [0.0, 0.0], forces, 3, 10)
    feed(detector, samples[:5])
    assert detector.onset.sample == samples[3]
    detector.rearm()
    assert detector.onset is None
    assert feed(detector, samples[5:]) == [Onset(samples[5], SettlingFrom.FIRST_SAMPLE)]


def test_the_sample_period_is_the_median_interval():
    detector = OnsetDetector(1e-6)
    assert detector.sample_period() == math.inf
    for t in (0.0, 0.25, 0.5, 0.75, 5.0, 5.25, 5.5):
        detector.record(JointSample(t, 0.0, 0.0))
    assert detector.sample_period() == 0.25


# --- the onset of a release: the departure ------------------------------------------

def held_then_released(theta_held, release_at, count, speed=0.5):
    """Return an encoder's stream (no effort): held, then moving at ``speed`` from the release."""
    return [JointSample(k * PERIOD, theta_held + max(0.0, (k - release_at) * PERIOD * speed),
                        0.0 if k < release_at else speed) for k in range(count)]


def test_the_onset_of_a_release_is_the_last_held_sample(paper_config):
    config = paper_config('paper_sim_stable')
    detector, _ = detector_for(config)
    samples = held_then_released(config.theta0, 40, 200)
    onsets = feed(detector, samples)
    assert len(onsets) == 1 and onsets[0].settling_from is SettlingFrom.RELEASE
    assert onsets[0].witnessed
    # Sample 40 is the release instant, the last at the held angle.
    assert onsets[0].sample == samples[40]
    # The replay runs to the crossing: the first sample more than release_threshold away.
    crossing = next(k for k, s in enumerate(samples)
                    if abs(s.theta - config.theta0) > detector.release_threshold)
    assert crossing > 41
    assert onsets[0].replay == tuple(samples[41:crossing + 1])


def test_the_departure_allows_one_count_of_the_held_reading(paper_config):
    # Held, the reading flickers between two counts; the link leaves upwards.
    config = paper_config('paper_sim_stable')
    held = config.theta0
    readings = [held + COUNT * (k % 2) for k in range(40)] + [held + COUNT * (k - 39)
                                                              for k in range(40, 80)]
    samples = [JointSample(k * PERIOD, theta, 0.0) for k, theta in enumerate(readings)]
    # Exact readings (resolution 0): the last sample reading the held count, 38.
    exact, _ = detector_for(config)
    assert feed(exact, samples)[0].sample == samples[38]
    # One count allowed: the last sample within one count, 40 (two counts from 41 on).
    counted, _ = detector_for(config, resolution=COUNT)
    onset = feed(counted, samples)[0]
    assert onset.sample == samples[40] and onset.settling_from is SettlingFrom.RELEASE
    assert onset.replay[-1].theta - held > counted.release_threshold


def test_the_release_threshold_sets_the_crossing_not_the_departure(paper_config):
    config = paper_config('paper_sim_stable')
    samples = held_then_released(config.theta0, 10, 100)
    onsets = []
    for threshold in (1e-3, 1e-2):
        detector, _ = detector_for(config, release_threshold=threshold)
        onsets.append(feed(detector, samples)[0])
    assert onsets[0].sample == onsets[1].sample == samples[10]
    assert onsets[0].replay[-1].t < onsets[1].replay[-1].t


def test_a_held_link_never_starts_the_run(paper_config):
    config = paper_config('paper_sim_stable')
    detector, _ = detector_for(config, resolution=COUNT)
    # Encoder noise of a count or two stays below the threshold.
    samples = [JointSample(k * PERIOD, config.theta0 + (k % 3) * 4e-4, 0.0) for k in range(300)]
    assert feed(detector, samples) == []


def test_a_departure_no_longer_among_the_recent_samples_is_timed_from_the_crossing(
        paper_config):
    # Ten samples kept: by the crossing, 33 samples on, the held ones are gone.
    config = paper_config('paper_sim_stable')
    detector, _ = detector_for(config, capacity=10)
    samples = held_then_released(config.theta0, 40, 200, speed=0.02)
    onsets = feed(detector, samples)
    crossing = next(s for s in samples if abs(s.theta - config.theta0) > 1e-2)
    assert onsets == [Onset(crossing, SettlingFrom.AFTER_LOSS)]
    assert not onsets[0].witnessed


# --- the departure and the release instant on the model -----------------------------

def quantised(theta, scaling):
    """Return what an encoder of ``scaling`` reads at ``theta``: its counts, scaled back."""
    return scaling.angle(counts_of(theta, scaling, signed=True))


def from_rest(config, tensions, start):
    """Return theta_from_rest for release_instant: PenalisedRig let go at rest from ``start``."""
    def theta_from_rest(t_release, times):
        rig = PenalisedRig(config.geometry, config.dynamics, start, 0.0, t0=t_release)
        rig.set_tensions(tensions)
        return np.array([start if t <= t_release else rig.advance(t)[0] for t in times])
    return theta_from_rest


def released_readings(config, scaling, t_release, rate, duration):
    """Return stamps and readings of a rig held at theta0 and let go at ``t_release``."""
    analysis = analyse(config, with_stable_set=False)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    rig.set_tensions(analysis.tensions)
    rig.hold()
    t = np.arange(int(duration * rate)) / rate
    theta = []
    for stamp in t:
        if rig.held and stamp >= t_release:
            rig.release(at_time=t_release)
        theta.append(quantised(rig.advance(stamp)[0], scaling))
    return analysis, t, np.array(theta)


def departure_of(config, analysis, t, theta, resolution):
    """Return the departure and crossing indices the detector finds in these readings."""
    detector = OnsetDetector(1e-6, resolution=resolution)
    detector.arm(config.geometry, analysis.tensions)
    onsets = feed(detector, [JointSample(float(s), float(r), 0.0) for s, r in zip(t, theta)])
    assert len(onsets) == 1 and onsets[0].settling_from is SettlingFrom.RELEASE
    index = {float(s): k for k, s in enumerate(t)}
    return index[onsets[0].sample.t], index[onsets[0].replay[-1].t]


RATE = 500.0  # sim_rig's encoder: TPDO1 every 2 ms
PHASES = (0.0, 0.25, 0.5, 0.75)


@pytest.mark.parametrize('case, direction', [('paper_rig_stable', 1), ('paper_rig_stable', -1),
                                             ('paper_sim_stable', 1)])
def test_the_departure_brackets_the_release_at_every_phase(paper_config, case, direction):
    config = paper_config(case)
    scaling = EncoderScaling(16384, direction)
    for phase in PHASES:
        t_release = 0.5 + phase / RATE
        analysis, t, theta = released_readings(config, scaling, t_release, RATE, 1.2)
        departure, crossing = departure_of(config, analysis, t, theta, COUNT)
        model = from_rest(config, analysis.tensions,
                          float(mid_count(theta[0], COUNT, direction)))
        lo, hi = release_bracket(t, departure, crossing, COUNT, model)
        assert lo <= t_release < hi
        # A narrow bracket against the crossing's delay.
        assert hi - lo < 0.5 * (t[crossing] - t_release)


@pytest.mark.parametrize('direction', [1, -1])
def test_release_instant_brings_the_model_within_1e_3_rad(paper_config, direction):
    # The hardware path's rig, its encoder's counts, released at four phases
    # of the sample period: the model from the fitted instant, at the
    # held count's middle and at rest, follows every reading within 1e-3 rad.
    config = paper_config('paper_rig_stable')
    scaling = EncoderScaling(16384, direction)
    for phase in PHASES:
        t_release = 0.5 + phase / RATE
        analysis, t, theta = released_readings(config, scaling, t_release, RATE, 2.0)
        departure, crossing = departure_of(config, analysis, t, theta, COUNT)
        model = from_rest(config, analysis.tensions,
                          float(mid_count(theta[0], COUNT, direction)))
        fitted = release_instant(t, theta, departure, crossing, COUNT, model, direction)
        after = slice(departure, None)
        deviation = np.abs(mid_count(theta[after], COUNT, direction)
                           - model(fitted, t[after]))
        assert deviation.max() <= 1e-3
        # Started at the departure instead (the monitor's origin), it is worse.
        late = np.abs(mid_count(theta[after], COUNT, direction)
                      - model(float(t[departure]), t[after]))
        assert deviation.max() <= late.max()


# --- the departure from sim_rig's CAN encoder ---------------------------------------

def test_the_departure_from_sim_rigs_can_encoder(paper_config):
    # sim_rig's encoder_output:=can path without ROS: a held, then released
    # PenalisedRig published by the simulated CiA 406 encoder on a virtual
    # bus, decoded as the driver decodes it, fed to the monitor's tracker.
    config = paper_config('paper_rig_stable')
    analysis = analyse(config, with_stable_set=False)
    scaling = EncoderScaling(16384)
    channel = f'onset-{uuid.uuid4().hex[:8]}'
    master = can.Bus(interface='virtual', channel=channel)
    encoder = SimulatedEncoder(can.Bus(interface='virtual', channel=channel), 2, scaling)
    protocol = Cia406Protocol(node_id=2, nmt_start=False)
    unwrap = Unwrapper(protocol.field_range, centred=True)
    velocity = VelocityEstimator(50.0)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3, resolution=2.0 * math.pi / 16384)
    tracker.command(analysis, config.geometry, config.dynamics)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, 0.0)
    rig.set_tensions(analysis.tensions)
    rig.hold()
    t_release = 0.5 + 0.3 / RATE
    stamps, readings = [], []
    try:
        encoder.start()
        master.send(can.Message(arbitration_id=cia406.NMT_COB_ID, is_extended_id=False,
                                data=bytes([0x01, 0x02])))
        assert wait_until(lambda: str(encoder.state) == 'operational')
        for k in range(int(4.0 * RATE)):
            t = k / RATE
            if rig.held and t >= t_release:
                rig.release(at_time=t_release)
            assert encoder.publish(t, rig.advance(t)[0])
            while True:  # the frame just sent (heartbeats and others pass)
                message = master.recv(DEADLINE)
                assert message is not None, f'no TPDO1 within {DEADLINE} s'
                decoded = protocol.handle(message.arbitration_id, message.data,
                                          message.timestamp)
                if isinstance(decoded, Position):
                    break
            theta = scaling.angle(unwrap(decoded.counts))
            stamps.append(t)
            readings.append(theta)
            tracker.update(t, theta, velocity(t, theta))
    finally:
        encoder.stop()
        master.shutdown()
    assert readings[0] == quantised(config.theta0, scaling)
    assert tracker.settling_from == 'release' and tracker.start_witnessed
    departure = stamps.index(tracker.run_started)
    crossing = next(k for k, r in enumerate(readings) if abs(r - readings[0]) > 1e-2)
    # The departure: the last reading within a count of the held one.
    assert abs(readings[departure] - readings[0]) <= COUNT * (1 + 1e-6)
    assert abs(readings[departure + 1] - readings[0]) > COUNT
    model = from_rest(config, analysis.tensions, float(mid_count(readings[0], COUNT)))
    lo, hi = release_bracket(stamps, departure, crossing, COUNT, model)
    assert lo <= t_release < hi
    # The run is timed from there: converged, its settling time from the departure.
    assert tracker.state == 'converged'
    assert tracker.run_started - t_release < 0.5 * (stamps[crossing] - t_release)


# --- what the resolution does to the band -------------------------------------------

def test_a_tolerance_under_three_counts_is_warned_of():
    warning = resolution_warning(1e-3, COUNT)
    assert 'tolerance' in warning and '2.61 encoder counts' in warning
    assert resolution_warning(3.0 * COUNT, COUNT) is None
    assert resolution_warning(1e-2, COUNT) is None
    assert resolution_warning(1e-3, 0.0) is None  # exact readings


def test_a_gap_in_the_stamps_counts_the_samples_it_lost():
    period = 0.01
    # A late stamp is no loss; two periods are one sample lost, ten periods nine.
    assert [missing_samples(gap, period) for gap in (0.01, 0.0149, 0.02, 0.1)] == [0, 0, 1, 9]
    # Without a period (too few samples) nothing is known lost.
    assert missing_samples(5.0, math.inf) == 0 and missing_samples(5.0, math.nan) == 0
