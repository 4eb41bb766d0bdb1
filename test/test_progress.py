"""The tools' progress bar: drawn on a terminal, after a delay; nothing elsewhere."""

import io

from musculo_ros.tools.progress import progress_bar, SHOW_AFTER


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_no_bar_off_a_terminal():
    stream = io.StringIO()
    with progress_bar(10, unit='trajectories', stream=stream) as bar:
        assert bar.disable
        bar.update(10)
    assert stream.getvalue() == ''


def test_on_a_terminal_the_bar_waits_before_it_shows():
    stream = _Terminal()
    with progress_bar(10, unit='trajectories', description='basin_map', stream=stream) as bar:
        assert not bar.disable and bar.delay == SHOW_AFTER
        bar.update(3)  # within the delay: nothing yet
        assert stream.getvalue() == ''
        # As if the work had taken that long (tqdm's own clock of the bar).
        bar.start_t -= SHOW_AFTER
        bar.last_print_t -= SHOW_AFTER
        bar.update(2)
        assert 'basin_map' in stream.getvalue() and '5/10' in stream.getvalue()
