"""The diagnostic vocabulary: the words the statuses carry and the levels of the message."""

import math

from diagnostic_msgs.msg import DiagnosticStatus
from musculo_ros.core.convergence import ConvergenceTracker
from musculo_ros.core.monitor_rules import status_values
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import (EquilibriumKind, ExactVerdict, Level, RestingPlace,
                                         RunState, SettlingFrom, text)
import numpy as np
import pytest

# The words of the musculo_ros/stability status and of the JSON outputs, as their
# readers (closed_loop, the demo, scripts) compare them: the wire contract.
WORDS = {
    RunState: ['waiting', 'converging', 'converged', 'diverged', 'stale'],
    SettlingFrom: ['command', 'release', 'first joint state',
                   'first joint state after lost samples'],
    RestingPlace: ['unknown', 'theta_d', 'joint_limit', 'equilibrium', 'elsewhere', 'moving'],
    ExactVerdict: ['asymptotically_stable', 'unstable', 'degenerate'],
    EquilibriumKind: ['interior', 'joint_limit'],
}


@pytest.mark.parametrize('words', list(WORDS))
def test_the_values_are_the_words_the_statuses_carry(words):
    assert [member.value for member in words] == WORDS[words]
    for member in words:
        # A log line, a status value and a JSON string all get the word itself.
        assert str(member) == f'{member}' == member.value
        assert type(member.value) is str


@pytest.mark.parametrize('level, byte', [(Level.OK, DiagnosticStatus.OK),
                                         (Level.WARN, DiagnosticStatus.WARN),
                                         (Level.ERROR, DiagnosticStatus.ERROR),
                                         (Level.STALE, DiagnosticStatus.STALE)])
def test_levels_are_the_bytes_of_diagnostic_status(level, byte):
    assert bytes([level]) == byte


def test_there_are_the_four_levels_of_diagnostic_status():
    assert [member.name for member in Level] == ['OK', 'WARN', 'ERROR', 'STALE']


def test_every_resting_place_is_said_in_words():
    phrases = [place.phrase for place in RestingPlace]
    assert len(set(phrases)) == len(phrases)
    # Words, not the identifier ('resting at joint_limit' put the value in a sentence).
    assert all(' ' in phrase and '_' not in phrase.replace('theta_d', '')
               for phrase in phrases)


def test_a_status_carries_the_values_of_the_members(paper_config):
    config = paper_config('paper_sim_unstable')
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analyse(config, with_stable_set=False), config.geometry, config.dynamics)
    tracker.update(0.0, config.theta0, 0.0)
    values = status_values(tracker, 's')
    assert values['state'] == tracker.state.value and type(values['state']) is str
    assert values['settling_from'] == tracker.settling_from.value
    assert values['exact_verdict'] == ExactVerdict.UNSTABLE.value
    assert type(values['exact_verdict']) is str


@pytest.mark.parametrize('value, expected', [
    (None, 'none'), (True, 'true'), (False, 'false'), (np.bool_(True), 'true'),
    (np.bool_(False), 'false'), (math.nan, 'nan'), (np.float64('nan'), 'nan'),
    (math.pi, '3.14159265'), (2.0 / 3.0, '0.666666667'), (-1.0 / 7.0, '-0.142857143'),
    (1.0, '1'), (0.0, '0'), (1234567890.5, '1.23456789e+09'), (1.5e-12, '1.5e-12'),
    (np.float64(math.e), '2.71828183'), (math.inf, 'inf'), (7, '7'), ('converged', 'converged'),
    (RunState.STALE, 'stale'),
])
def test_text(value, expected):
    assert text(value) == expected
