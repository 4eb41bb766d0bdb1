"""
The stability monitor's rules, free of ROS: what a command is, what a run reports.

- :func:`same_direction`: whether two tensions are one scaled, a ramp;
- :func:`classify_command`: whether the latest theta_d and tensions are a
  new command to analyse, the one already analysed, the same one scaled
  (a ramp of the commander), or not yet a command at all (no target or no
  tensions, or tensions that do not balance at theta_d).
- :class:`MismatchWatch`: unbalanced commands that last are a
  misconfiguration (nodes on different parameter files), reported as an
  ERROR status rather than an eternal ``waiting``.
- :func:`level_and_message` and :func:`status_values`: the level, message
  and key/values of the ``musculo_ros/stability`` status;
- the texts the monitor and ``analyze_bag`` both say: :func:`unbalanced_text`,
  :func:`mismatch_text`, :func:`settled_text`, :func:`equilibria_text`,
  :func:`summary_line`.
- :func:`run_key` and :func:`status_of_session`: which run a status
  belongs to, so that a late status of an earlier run (another monitor,
  another command) is never taken for the verdict of the current one.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Sequence
import enum
from typing import Mapping, Optional

from musculo_ros.core.convergence import ConvergenceTracker
from musculo_ros.core.model import potential_slope, RigGeometry
from musculo_ros.core.stability import Equilibrium, StabilityAnalysis
from musculo_ros.core.vocabulary import (EquilibriumKind, ExactVerdict, Level, RunState,
                                         SettlingFrom, text)
from musculo_ros.core.wire import JOINT_STATES
import numpy as np
import numpy.typing as npt

# Tensions closer than this (relative) to the last analysed ones are the same command.
SAME_COMMAND = 1e-9
# Tensions balance at theta_d when |P'(theta_d)| is below this share of |F| |J|.
BALANCED = 1e-6
# Seconds of unbalanced commands before the monitor reports a mismatch.
MISMATCH_PATIENCE = 2.0
# What unbalanced tensions that last mean: the nodes disagree on the rig.
SAME_FILE_QUESTION = 'are all nodes on the same parameter file?'


class CommandKind(enum.Enum):
    """What the latest theta_d and tensions are to the monitor."""

    INCOMPLETE = 'incomplete'  # no theta_d yet, no tensions yet, or all zero
    UNBALANCED = 'unbalanced'  # tensions that do not hold the link at theta_d
    SAME = 'same'              # the command already analysed
    RESCALED = 'rescaled'      # the same direction, scaled: a ramp, the same run
    NEW = 'new'                # a new command: analyse it, start a run


def balanced(geometry: RigGeometry, theta_d: float, tensions: npt.ArrayLike) -> bool:
    """Return whether tensions F hold the link at theta_d: P'(theta_d) = 0 to BALANCED."""
    tensions = np.asarray(tensions, dtype=float)
    if not np.any(tensions):
        return False
    scale = float(np.sum(tensions) * np.max(np.abs(geometry.moment_arms(theta_d))))
    return abs(float(potential_slope(geometry, theta_d, tensions))) <= BALANCED * scale


def same_direction(tensions: npt.ArrayLike, reference: npt.ArrayLike) -> bool:
    """
    Return whether ``tensions`` are ``reference`` scaled by a positive factor: a ramp.

    Each is normalised by its sum and the two compared to SAME_COMMAND
    (relative); tensions that sum to zero or less have no direction.
    """
    tensions = np.asarray(tensions, dtype=float)
    reference = np.asarray(reference, dtype=float)
    total, reference_total = float(np.sum(tensions)), float(np.sum(reference))
    return total > 0.0 and reference_total > 0.0 and bool(np.allclose(
        tensions / total, reference / reference_total, rtol=SAME_COMMAND, atol=0.0))


def classify_command(geometry: RigGeometry, theta_d: Optional[float],
                     tensions: Optional[npt.ArrayLike],
                     analysed: Optional[tuple[float, npt.ArrayLike]]) -> CommandKind:
    """
    Classify the latest ``theta_d`` (rad) and ``tensions`` (N) as a :class:`CommandKind`.

    ``analysed`` is ``(theta_d, tensions)`` of the command last analysed, or
    None. A target whose tensions are still on their way, or tensions
    mid-way between two targets, do not balance: they are no command yet.
    """
    if theta_d is None or tensions is None or not np.any(tensions):
        return CommandKind.INCOMPLETE
    tensions = np.asarray(tensions, dtype=float)
    if not balanced(geometry, theta_d, tensions):
        return CommandKind.UNBALANCED
    if analysed is None:
        return CommandKind.NEW
    last_theta_d, last_tensions = analysed
    if last_theta_d != theta_d:
        return CommandKind.NEW
    last_tensions = np.asarray(last_tensions, dtype=float)
    if np.allclose(tensions, last_tensions, rtol=SAME_COMMAND, atol=0.0):
        return CommandKind.SAME
    if same_direction(tensions, last_tensions):
        return CommandKind.RESCALED
    return CommandKind.NEW


class MismatchWatch:
    """
    Says when the same unbalanced tensions have lasted ``patience`` seconds.

    Fed the kind of every command with its tensions and the time it was
    seen (any steady clock, in s). Tensions on their way between two
    targets (a ramp) change from one setpoint to the next and are never a
    mismatch; the same tensions, republished and still unbalanced, are:
    the nodes disagree on the rig. A balanced command ends the mismatch.
    """

    def __init__(self, patience: float = MISMATCH_PATIENCE) -> None:
        self.patience = patience
        self._since: Optional[float] = None
        self._tensions: Optional[npt.NDArray[np.float64]] = None
        self.mismatched = False

    def observe(self, kind: CommandKind, now: float,
                tensions: Optional[npt.ArrayLike] = None) -> bool:
        """Take one command's kind at time ``now``; return whether it is a mismatch."""
        if kind is CommandKind.UNBALANCED:
            seen = None if tensions is None else np.array(tensions, dtype=float)
            if self._since is None or seen is None or self._tensions is None \
                    or not np.array_equal(seen, self._tensions):
                self._since, self._tensions = now, seen
            self.mismatched = now - self._since > self.patience
        elif kind is not CommandKind.INCOMPLETE:
            self._since = self._tensions = None
            self.mismatched = False
        return self.mismatched


def several_sources(publishers: Sequence[str]) -> Optional[str]:
    """
    Return the ERROR message when more than one node publishes joint states, else None.

    ``publishers`` are the fully qualified node names of the publishers
    of ``/joint_states``, one per publisher: two processes of the same
    name (a stray ``sim_rig`` left running) count twice. Two rigs in one
    domain interleave their angles: no verdict on that mix would mean
    anything.
    """
    if len(publishers) <= 1:
        return None
    counts = collections.Counter(publishers)
    names = ', '.join(name if count == 1 else f'{name} x{count}'
                      for name, count in sorted(counts.items()))
    return (f'{len(publishers)} publishers of /{JOINT_STATES} ({names}): no verdict on a mix '
            'of two rigs; stop all but one')


def level_and_message(tracker: ConvergenceTracker, mismatched: bool = False,
                      sources_error: Optional[str] = None) -> tuple[Level, str]:
    """Return the :class:`Level` and message of a run as the tracker sees it."""
    analysis = tracker.analysis
    state = tracker.state
    if sources_error is not None:
        return Level.ERROR, sources_error
    if state is RunState.STALE:
        return Level.ERROR, 'stale: no joint states'
    if mismatched:
        return Level.ERROR, mismatch_text()
    if state is RunState.DIVERGED:
        return Level.ERROR, (
            'diverged' + ('' if tracker.consistent else ', contradicting the prediction'))
    if analysis is None or state is RunState.WAITING:
        return Level.OK, 'waiting for joint states and a command'
    if analysis.exact_verdict is ExactVerdict.UNSTABLE:
        return Level.ERROR, f'{state}; theta_d predicted unstable'
    if not tracker.consistent:
        return Level.ERROR, f'{state}, contradicting the prediction'
    if not analysis.theorem.holds:
        return Level.WARN, f'{state}; theta_d not guaranteed by thm:sc'
    return Level.OK, f'{state} as predicted'


def run_key(session: str, run: int) -> str:
    """Return the ``run`` key of a status: ``<session>/<run number>``."""
    return f'{session}/{run}'


def status_of_session(values: Mapping[str, str], session: str) -> bool:
    """Return whether a status's key/values belong to a run of monitoring ``session``."""
    return values.get('session') == session and values.get('run', '').startswith(
        f'{session}/')


def status_values(tracker: ConvergenceTracker, session: str, mismatched: bool = False,
                  publishers: Iterable[str] = ()) -> dict[str, str]:
    """Return the key/values of the status, as strings, in the order published."""
    analysis = tracker.analysis
    state = tracker.state
    return {
        'session': session,
        'run': run_key(session, tracker.run),
        'run_started': text(tracker.run_started),
        'state': state.value,
        'theta_d': text(tracker.theta_d),
        'theta': text(tracker.theta),
        'error': text(tracker.error),
        'theorem_holds': text(None if analysis is None else analysis.theorem.holds),
        'exact_verdict': 'unknown' if analysis is None else analysis.exact_verdict.value,
        'stiffness': text(None if analysis is None else analysis.stiffness),
        'settling_time': text(tracker.settling_time),
        'settling_from': tracker.settling_from.value,
        'consistent': text(tracker.consistent),
        'prediction': 'none' if tracker.prediction is None else tracker.prediction.reason,
        'tensions': ('none' if analysis is None
                     else ' '.join(f'{f:.6g}' for f in analysis.tensions)),
        'basin': ('none' if analysis is None or analysis.basin is None
                  else f'{analysis.basin[0]:.6g} {analysis.basin[1]:.6g}'),
        'resting_place': (tracker.resting_place().value if state is RunState.DIVERGED
                          else 'none'),
        'parameter_mismatch': text(mismatched),
        'joint_state_publishers': ' '.join(sorted(publishers)) or 'none',
    }


def unbalanced_text(tensions: Optional[npt.ArrayLike] = None,
                    theta_d: Optional[float] = None) -> str:
    """Say that tensions (N) do not balance at theta_d (rad): with their values when given."""
    if tensions is None or theta_d is None:
        which, at = 'the tensions', ''
    else:
        forces = np.asarray(tensions, dtype=float)
        which, at = f'tensions ({forces[0]:.4f}, {forces[1]:.4f}) N', f' = {theta_d:.6f} rad'
    return f'{which} do not balance at theta_d{at} for this geometry'


def mismatch_text(tensions: Optional[npt.ArrayLike] = None,
                  theta_d: Optional[float] = None) -> str:
    """Say what a lasting mismatch is (:class:`MismatchWatch`): the status's message, the log's."""
    return f'{unbalanced_text(tensions, theta_d)}: {SAME_FILE_QUESTION}'


def settled_text(settling_time: float, settling_from: SettlingFrom) -> str:
    """Say how long a run took to settle, and from what: 'after 2.150 s from the command'."""
    return f'after {settling_time:.3f} s from the {settling_from.value}'


def equilibria_text(equilibria: Sequence[Equilibrium]) -> str:
    """List equilibria (rad) as '+0.2618s, +1.5718s (limit) rad (s stable, u unstable)'."""
    if not equilibria:
        return 'none'
    listed = ', '.join(f'{e.theta:+.4f}{"s" if e.stable else "u"}'
                       f'{" (limit)" if e.kind is EquilibriumKind.JOINT_LIMIT else ""}'
                       for e in equilibria)
    return f'{listed} rad (s stable, u unstable)'


def summary_line(analysis: StabilityAnalysis) -> str:
    """Return the one-line summary logged for each new command."""
    theorem = 'guaranteed by thm:sc' if analysis.theorem.holds else 'NOT guaranteed by thm:sc'
    basin = ('none' if analysis.basin is None
             else f'[{analysis.basin[0]:+.4f}, {analysis.basin[1]:+.4f}]')
    return (f'theta_d = {analysis.theta_d:.6f} rad, F = ({analysis.tensions[0]:.4f}, '
            f"{analysis.tensions[1]:.4f}) N: {theorem}; P''(theta_d) = "
            f'{analysis.stiffness:+.5g} N m/rad ({analysis.exact_verdict.value}); '
            f'equilibria {equilibria_text(analysis.equilibria)}; basin {basin} rad')
