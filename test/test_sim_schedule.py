"""sim_rig's scheduler: whole bursts, at most wake_rate a wall second; a change answered."""

from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.sim_schedule import MAX_BURST, SampleGrid, wake_plan
import pytest


@pytest.mark.parametrize('rate, factor, wake_rate, burst', [
    (1000.0, 1.0, 100.0, 10),  # the bench: ten a wake-up
    (100.0, 5.0, 100.0, 5),  # the demo: 500 a wall second
    (1000.0, 1.0, 300.0, 4),  # whole bursts, at most wake_rate: 250 wake-ups
    (1000.0, 1.0, 1000.0, 1),
    (10.0, 1.0, 100.0, 1),  # slower than wake_rate: one wake-up a sample
])
def test_the_wake_plan_publishes_whole_bursts_at_most_wake_rate_times_a_second(
        rate, factor, wake_rate, burst):
    samples, period = wake_plan(rate, factor, wake_rate)
    assert samples == burst
    assert period == pytest.approx(burst / (rate * factor), rel=1e-12)
    assert 1.0 / period <= wake_rate * (1.0 + 1e-12)


def test_a_wake_plan_beyond_the_largest_burst_names_wake_rate():
    assert wake_plan(1000.0, 1.0, 2.0)[0] == MAX_BURST
    with pytest.raises(InvalidParameter, match='wake_rate: 1.9 Hz would publish 527 joint '
                                               'states a wake-up'):
        wake_plan(1000.0, 1.0, 1.9)
    with pytest.raises(InvalidParameter, match='lower rate or real_time_factor'):
        wake_plan(10000.0, 100.0, 1000.0)


def _wake(grid, now, published):
    """Publish what ``grid`` says is due at ``now``, as sim_rig does: (sample, stamp, now)."""
    for sample in grid.due(now):
        published.append((sample, grid.time_of(sample), now))
        grid.sent(sample)


def test_a_setpoint_mid_period_publishes_the_due_samples_and_wakes_for_the_first_showing_it():
    # The defaults: 1000 samples a second in bursts of ten, a wake-up every 10 ms.
    grid = SampleGrid(1000.0, 1.0)
    _, period = wake_plan(1000.0, 1.0, 100.0)
    published = []
    _wake(grid, period, published)  # the bursts' wake-up at 10 ms
    assert [sample for sample, _, _ in published] == list(range(11))
    arrival = 0.0153  # a setpoint, 5.3 samples into the next period
    showing = grid.first_showing(arrival)
    _wake(grid, arrival, published)  # at once: the samples due, with the old tensions
    assert [sample for sample, _, now in published if now == arrival] == [11, 12, 13, 14, 15]
    assert showing == 16  # the first at or after the arrival
    wait = grid.answer_wait(showing, arrival)
    assert wait == pytest.approx(0.0007, abs=1e-12)
    assert arrival + wait < 2 * period  # before the bursts' next wake-up
    _wake(grid, arrival + wait, published)  # the answer: that sample, alone
    assert published[-1][:2] == (16, 0.016)
    assert [sample for sample, _, now in published if now == arrival + wait] == [16]
    assert grid.answer_wait(showing, arrival + wait) is None  # out: nothing to wake for
    _wake(grid, 2 * period, published)  # the bursts go on
    samples = [sample for sample, _, _ in published]
    assert samples == list(range(21))  # none twice, none skipped
    # Every stamp on the grid k / rate, never the arrival time.
    assert all(stamp == sample / 1000.0 for sample, stamp, _ in published)
    assert arrival not in [stamp for _, stamp, _ in published]


def test_the_answer_waits_in_wall_seconds_and_at_once_when_the_sample_is_overdue():
    grid = SampleGrid(100.0, 5.0)  # the demo: 500 samples a wall second
    showing = grid.first_showing(0.013)
    assert showing == 2
    assert grid.answer_wait(showing, 0.013) == pytest.approx(0.007 / 5.0, abs=1e-12)
    # Behind (a burst cut short): the sample is due already, wake at once.
    assert grid.answer_wait(showing, 0.5) == 0.0


def test_a_change_shows_in_the_sample_at_its_time_or_the_next_one_not_yet_sent():
    grid = SampleGrid(1000.0, 1.0)
    assert grid.first_showing(0.003) == 3  # on the grid: that very sample
    for sample in grid.due(0.003):
        grid.sent(sample)
    assert grid.first_showing(0.003) == 4  # sample 3 is out already: the next
    assert grid.first_showing(0.0) == 4


def test_samples_are_marked_sent_in_order_only():
    grid = SampleGrid(1000.0, 1.0)
    grid.sent(0)
    with pytest.raises(ValueError, match='sample 2 published out of order: 1 is next'):
        grid.sent(2)


def test_one_wake_up_publishes_at_most_a_burst_of_the_samples_owed():
    grid = SampleGrid(1000.0, 1.0)
    assert grid.due(10.0) == range(0, MAX_BURST)
    assert grid.due(-1.0) == range(0, 0)
    assert grid.lag(10.0) == 10.0
