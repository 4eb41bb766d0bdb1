"""The stability monitor's rules: commands, mismatches, levels and status values, without ROS."""

from musculo_ros.core.config import config_from_parameters
from musculo_ros.core.convergence import ConvergenceTracker
from musculo_ros.core.dynamics import PenalisedRig
from musculo_ros.core.model import internal_force, joint_torque, potential_slope
from musculo_ros.core.monitor_rules import (
    classify_command, CommandKind, equilibria_text, level_and_message, MISMATCH_PATIENCE,
    mismatch_text, MismatchWatch, run_key, same_direction, settled_text, several_sources,
    status_of_session, status_values, summary_line)
from musculo_ros.core.stability import analyse, Equilibrium
from musculo_ros.core.vocabulary import EquilibriumKind, ExactVerdict, Level, RunState, \
    SettlingFrom
import numpy as np
import pytest

STATUS_KEYS = ('session', 'run', 'run_started', 'state', 'theta_d', 'theta', 'error',
               'theorem_holds', 'exact_verdict', 'stiffness', 'settling_time', 'settling_from',
               'consistent', 'prediction', 'tensions', 'basin', 'resting_place',
               'parameter_mismatch', 'joint_state_publishers')
WAITING = 'waiting for joint states and a command'


def loaded(tracker, t, theta, omega):
    """Feed a joint state whose effort shows the tensions commanded (none before a command)."""
    analysis = tracker.analysis
    effort = None if analysis is None else float(
        joint_torque(tracker._geometry, theta, analysis.tensions))
    return tracker.update(t, theta, omega, effort)


def v(config, theta_d=None):
    """Return the internal force at theta_d, muscle 1 at control.muscle1_tension."""
    theta_d = config.theta_d if theta_d is None else theta_d
    return internal_force(config.geometry, theta_d, config.control.muscle1_tension)


def run_config(config, t_end, rate=100.0, command_at=0.0, mismatched=False):
    """
    Simulate eq:peq, commanded at t = 0, loaded from ``command_at``; stop once diverged.

    Returns the tracker and, for every joint state, ``(state, level, message)``.
    """
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analyse(config, with_stable_set=False), config.geometry, config.dynamics)
    rig = PenalisedRig(config.geometry, config.dynamics, config.theta0, config.omega0)
    seen = []
    for k in range(int(t_end * rate) + 1):
        t = k / rate
        if t >= command_at and not rig.tensions.any():
            rig.set_tensions(v(config), at_time=t)
        theta, omega = rig.advance(t)
        state = tracker.update(t, theta, omega, rig.torque())
        seen.append((state,) + level_and_message(tracker, mismatched))
        if state is RunState.DIVERGED:
            break
    return tracker, seen


def with_values(config, **changes):
    values = config.as_parameters()
    values.update(changes)
    return config_from_parameters(values)


# --- classify_command ----------------------------------------------------------------

@pytest.mark.parametrize('theta_d, tensions', [
    (None, [7.84, 7.03]), (0.26, None), (None, None), (0.26, [0.0, 0.0]),
    (0.26, np.zeros(2))])
def test_no_target_or_no_tensions_is_no_command_yet(paper_config, theta_d, tensions):
    geometry = paper_config('paper_rig_stable').geometry
    assert classify_command(geometry, theta_d, tensions, None) is CommandKind.INCOMPLETE
    assert classify_command(geometry, theta_d, tensions,
                            (0.26, [7.84, 7.03])) is CommandKind.INCOMPLETE


def test_tensions_of_another_geometry_do_not_balance(paper_config):
    stable, unstable = paper_config('paper_rig_stable'), paper_config('paper_sim_unstable')
    assert stable.theta_d == unstable.theta_d  # both pi/12: only the geometry differs
    foreign = v(unstable)
    assert abs(float(potential_slope(stable.geometry, stable.theta_d, foreign))) > 1e-3
    assert classify_command(stable.geometry, stable.theta_d, foreign,
                            None) is CommandKind.UNBALANCED
    # Its own v(theta_d) balances there.
    assert classify_command(stable.geometry, stable.theta_d, v(stable),
                            None) is CommandKind.NEW


def test_tensions_of_another_theta_d_do_not_balance(paper_config):
    config = paper_config('paper_rig_stable')
    assert classify_command(config.geometry, config.theta_d + 0.1, v(config),
                            None) is CommandKind.UNBALANCED
    assert classify_command(config.geometry, config.theta_d + 0.1, v(config),
                            (config.theta_d, v(config))) is CommandKind.UNBALANCED


def test_new_same_and_rescaled_commands(paper_config):
    config = paper_config('paper_rig_stable')
    geometry, theta_d, forces = config.geometry, config.theta_d, v(config)
    assert classify_command(geometry, theta_d, forces, None) is CommandKind.NEW
    analysed = (theta_d, forces.copy())
    assert classify_command(geometry, theta_d, forces, analysed) is CommandKind.SAME
    assert classify_command(geometry, theta_d, list(forces), analysed) is CommandKind.SAME
    assert classify_command(geometry, theta_d, forces * (1.0 + 1e-10),
                            analysed) is CommandKind.SAME  # within rtol 1e-9
    # A ramp of the commander: the same direction, scaled.
    for scale in (0.5, 0.01, 1.0 + 1e-6):
        assert classify_command(geometry, theta_d, forces * scale,
                                analysed) is CommandKind.RESCALED
    other = theta_d + 0.2
    assert classify_command(geometry, other, v(config, other), analysed) is CommandKind.NEW


def test_same_direction_is_a_positive_scaling():
    reference = np.array([7.84, 7.03])
    for scale in (0.5, 0.01, 1.0 + 1e-6, 100.0):  # the setpoints of a ramp
        assert same_direction(reference * scale, reference)
    assert same_direction(list(reference * 3.0), tuple(reference))
    assert same_direction(reference * (1.0 + 1e-10), reference)  # a resend, rounded
    # Turned by more than SAME_COMMAND: another direction.
    assert not same_direction([7.84, 7.03 * (1.0 + 1e-7)], reference)
    assert not same_direction([7.03, 7.84], reference)
    # No direction: all zero, or a negative scaling.
    assert not same_direction([0.0, 0.0], reference)
    assert not same_direction(reference, [0.0, 0.0])
    assert not same_direction(-reference, reference)


def test_at_one_theta_d_balanced_tensions_lie_on_one_ray(paper_config):
    # <J(theta_d), F> = 0 fixes the direction of F: any other direction is
    # unbalanced, so there is no "new" command at an unchanged theta_d.
    config = paper_config('paper_rig_stable')
    geometry, theta_d, forces = config.geometry, config.theta_d, v(config)
    analysed = (theta_d, forces.copy())
    for turned in ([forces[0], forces[1] * 1.01], [forces[0] * 0.99, forces[1]],
                   [forces[0], 0.0]):
        assert classify_command(geometry, theta_d, turned, analysed) is CommandKind.UNBALANCED


def test_a_blend_between_two_targets_is_no_command(paper_config):
    config = paper_config('paper_rig_stable')
    geometry = config.geometry
    before, after = config.theta_d, config.theta_d + 0.3
    old, new = v(config, before), v(config, after)
    assert classify_command(geometry, after, new, (before, old)) is CommandKind.NEW
    for share in (0.25, 0.5, 0.75):
        blend = (1.0 - share) * old + share * new
        for theta_d in (before, after):
            assert classify_command(geometry, theta_d, blend,
                                    (before, old)) is CommandKind.UNBALANCED


# --- MismatchWatch -------------------------------------------------------------------

def test_the_same_unbalanced_tensions_for_too_long_are_a_mismatch():
    watch = MismatchWatch(patience=2.0)
    tensions = np.array([7.84, 7.97])
    for now in (10.0, 10.5, 11.0, 12.0):
        assert not watch.observe(CommandKind.UNBALANCED, now, tensions)
    assert watch.observe(CommandKind.UNBALANCED, 12.01, tensions.copy())
    assert watch.mismatched
    assert watch.observe(CommandKind.UNBALANCED, 30.0, list(tensions))


def test_the_default_patience():
    watch = MismatchWatch()
    assert watch.patience == MISMATCH_PATIENCE
    watch.observe(CommandKind.UNBALANCED, 0.0, [1.0, 2.0])
    assert not watch.observe(CommandKind.UNBALANCED, MISMATCH_PATIENCE, [1.0, 2.0])
    assert watch.observe(CommandKind.UNBALANCED, MISMATCH_PATIENCE + 0.1, [1.0, 2.0])


def test_a_ramp_is_never_a_mismatch():
    watch = MismatchWatch(patience=2.0)
    old, new = np.array([7.84, 7.03]), np.array([7.84, 6.0])
    for k in range(501):  # 10 s of unbalanced blends, 50 a second
        share = k / 500
        assert not watch.observe(CommandKind.UNBALANCED, k / 50, (1 - share) * old + share * new)


def test_a_balanced_command_ends_a_mismatch():
    for kind in (CommandKind.NEW, CommandKind.SAME, CommandKind.RESCALED):
        watch = MismatchWatch(patience=2.0)
        watch.observe(CommandKind.UNBALANCED, 0.0, [7.84, 7.97])
        assert watch.observe(CommandKind.UNBALANCED, 3.0, [7.84, 7.97])
        assert not watch.observe(kind, 3.1, [7.84, 7.03])
        assert not watch.mismatched
        # The watch starts again: the same unbalanced tensions need the full patience.
        assert not watch.observe(CommandKind.UNBALANCED, 3.2, [7.84, 7.97])
        assert not watch.observe(CommandKind.UNBALANCED, 5.0, [7.84, 7.97])
        assert watch.observe(CommandKind.UNBALANCED, 5.3, [7.84, 7.97])


def test_an_incomplete_command_leaves_the_watch_as_it_is():
    watch = MismatchWatch(patience=2.0)
    watch.observe(CommandKind.UNBALANCED, 0.0, [7.84, 7.97])
    assert watch.observe(CommandKind.UNBALANCED, 2.5, [7.84, 7.97])
    assert watch.observe(CommandKind.INCOMPLETE, 2.6)
    assert watch.mismatched
    # ... and does not restart the clock of one that is building up.
    watch = MismatchWatch(patience=2.0)
    watch.observe(CommandKind.UNBALANCED, 0.0, [7.84, 7.97])
    assert not watch.observe(CommandKind.INCOMPLETE, 1.5)
    assert watch.observe(CommandKind.UNBALANCED, 2.5, [7.84, 7.97])


# --- level_and_message ---------------------------------------------------------------

def test_waiting_before_any_command_is_ok(paper_config):
    config = paper_config('paper_rig_stable')
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    assert level_and_message(tracker) == (Level.OK, WAITING)
    for k in range(10):
        tracker.update(k * 0.01, config.theta0, 0.0, 0.0)
    assert tracker.state is RunState.WAITING
    assert level_and_message(tracker) == (Level.OK, WAITING)


@pytest.mark.parametrize('case', ['paper_sim_stable', 'paper_rig_stable'])
def test_a_case_the_paper_calls_stable_is_ok_throughout(paper_config, case):
    config = paper_config(case)
    tracker, seen = run_config(config, 8.0, command_at=0.5)
    # Limp until the rig takes the command: waiting, and that is fine.
    assert seen[0] == (RunState.WAITING, Level.OK, WAITING)
    assert {level for _, level, _ in seen} == {Level.OK}
    messages = [message for _, _, message in seen]
    assert 'converging as predicted' in messages
    assert messages[-1] == 'converged as predicted'
    assert seen[-1][0] is RunState.CONVERGED


@pytest.mark.parametrize('case, t_end', [('paper_sim_unstable', 12.0),
                                         ('paper_rig_unstable', 5.0)])
def test_a_case_the_paper_calls_unstable_is_an_error_until_it_diverges(paper_config, case,
                                                                       t_end):
    config = paper_config(case)
    tracker, seen = run_config(config, t_end, command_at=0.5)
    assert seen[0] == (RunState.WAITING, Level.OK, WAITING)
    converging = [(level, message) for state, level, message in seen
                  if state is RunState.CONVERGING]
    assert converging
    assert set(converging) == {(Level.ERROR, 'converging; theta_d predicted unstable')}
    # Diverged as the exact criterion says it must: an error, but no contradiction.
    assert seen[-1] == (RunState.DIVERGED, Level.ERROR, 'diverged')
    assert tracker.consistent
    values = status_values(tracker, 's')
    assert values['state'] == 'diverged'
    assert values['resting_place'] == 'joint_limit'
    assert values['theorem_holds'] == 'false'
    assert values['exact_verdict'] == 'unstable'
    assert values['basin'] == 'none'
    assert values['settling_time'] == 'nan'


def test_a_stable_theta_d_the_theorem_does_not_guarantee_is_a_warning(paper_config):
    base = paper_config('paper_rig_stable')
    full = analyse(base)
    theorem_hi = full.theorem.interval[1]
    stable = [iv for iv in full.stable_intervals if iv[0] < theorem_hi < iv[1]]
    assert stable, 'the exact stable set should reach beyond the theorem'
    theta_d = 0.5 * (theorem_hi + stable[0][1])
    assert max(v(base, theta_d)) <= base.control.max_tension
    config = with_values(base, theta_d=theta_d, theta0=theta_d - 0.2)
    analysis = analyse(config, with_stable_set=False)
    assert not analysis.theorem.holds
    assert analysis.exact_verdict is ExactVerdict.ASYMPTOTICALLY_STABLE
    tracker, seen = run_config(config, 4.0)
    levels = {(state, level, message) for state, level, message in seen}
    assert levels == {
        (RunState.CONVERGING, Level.WARN, 'converging; theta_d not guaranteed by thm:sc'),
        (RunState.CONVERGED, Level.WARN, 'converged; theta_d not guaranteed by thm:sc')}
    assert tracker.consistent


def test_leaving_the_basin_is_an_error_contradicting_the_prediction(paper_config):
    config = paper_config('paper_rig_unstable').with_theta_d(-0.8)
    analysis = analyse(config, with_stable_set=False)
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analysis, config.geometry, config.dynamics)
    assert analysis.theorem.interval is None  # stable, yet not guaranteed by thm:sc
    loaded(tracker, 0.0, -0.7, 0.0)
    assert level_and_message(tracker) == (
        Level.WARN, 'converging; theta_d not guaranteed by thm:sc')
    loaded(tracker, 0.01, analysis.basin[1] + 0.05, 0.0)
    assert level_and_message(tracker) == (Level.ERROR, 'diverged, contradicting the prediction')


def test_stale_is_an_error_whatever_the_run(paper_config):
    config = paper_config('paper_rig_stable')
    tracker = ConvergenceTracker(1e-3, 0.2, 1e-3)
    tracker.mark_stale()
    assert level_and_message(tracker) == (Level.ERROR, 'stale: no joint states')
    tracker.command(analyse(config, with_stable_set=False), config.geometry, config.dynamics)
    loaded(tracker, 0.0, config.theta_d, 0.0)
    for k in range(1, 40):
        loaded(tracker, k * 0.01, config.theta_d, 0.0)
    assert level_and_message(tracker) == (Level.OK, 'converged as predicted')
    tracker.mark_stale()
    assert level_and_message(tracker) == (Level.ERROR, 'stale: no joint states')
    assert level_and_message(tracker, mismatched=True)[0] is Level.ERROR


def test_a_parameter_mismatch_is_an_error_even_when_converged(paper_config):
    config = paper_config('paper_rig_stable')
    tracker, seen = run_config(config, 4.0, mismatched=True)
    assert seen[-1][0] is RunState.CONVERGED
    assert level_and_message(tracker) == (Level.OK, 'converged as predicted')
    for _, level, message in seen:
        assert level is Level.ERROR
        assert 'same parameter file' in message
    fresh = ConvergenceTracker(1e-3, 0.5, 1e-3)
    assert level_and_message(fresh, mismatched=True)[0] is Level.ERROR


# --- status values, runs and sessions -------------------------------------------------

def test_status_values_of_a_converged_run(paper_config):
    config = paper_config('paper_sim_stable')
    tracker, _ = run_config(config, 8.0, command_at=0.5)
    values = status_values(tracker, 'abc123')
    assert tuple(values) == STATUS_KEYS
    # Plain text, no enum member: the message carries exactly these strings.
    assert all(type(value) is str for value in values.values())
    assert values['session'] == 'abc123'
    assert values['run'] == 'abc123/1'
    assert values['state'] == 'converged'
    assert float(values['run_started']) == pytest.approx(0.5, abs=1e-9)
    assert float(values['theta_d']) == pytest.approx(config.theta_d, rel=1e-9)
    assert float(values['settling_time']) == pytest.approx(tracker.settling_time, rel=1e-8)
    assert values['settling_from'] == 'command'
    assert values['consistent'] == 'true'
    assert values['theorem_holds'] == 'true'
    assert values['exact_verdict'] == 'asymptotically_stable'
    assert values['resting_place'] == 'none'
    assert values['parameter_mismatch'] == 'false'
    assert values['joint_state_publishers'] == 'none'
    assert status_values(tracker, 'abc123', mismatched=True)['parameter_mismatch'] == 'true'
    assert status_values(tracker, 'abc123', publishers=('/sim_rig',))[
        'joint_state_publishers'] == '/sim_rig'
    tensions = [float(x) for x in values['tensions'].split()]
    assert tensions == pytest.approx(list(v(config)), rel=1e-6)
    assert float(values['stiffness']) > 0.0


def test_status_values_before_any_command():
    values = status_values(ConvergenceTracker(1e-3, 0.5, 1e-3), 's')
    assert tuple(values) == STATUS_KEYS
    assert values['run'] == 's/0'
    assert values['state'] == 'waiting'
    for key in ('run_started', 'theorem_holds', 'stiffness', 'prediction', 'tensions', 'basin',
                'resting_place'):
        assert values[key] == 'none', key
    assert values['exact_verdict'] == 'unknown'
    assert values['theta_d'] == 'nan'


def test_the_run_key_counts_commands(paper_config):
    config = paper_config('paper_rig_stable')
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    for n, theta_d in enumerate((0.1, 0.2, 0.2, 0.3), start=1):
        tracker.command(analyse(config, theta_d=theta_d, with_stable_set=False),
                        config.geometry, config.dynamics)
        loaded(tracker, n * 0.01, theta_d, 0.0)
        assert status_values(tracker, 'sess')['run'] == run_key('sess', n) == f'sess/{n}'


def test_a_status_belongs_to_its_own_session_only(paper_config):
    config = paper_config('paper_rig_stable')
    tracker = ConvergenceTracker(1e-3, 0.5, 1e-3)
    tracker.command(analyse(config, with_stable_set=False), config.geometry, config.dynamics)
    mine = status_values(tracker, 'a1b2')
    assert status_of_session(mine, 'a1b2')
    assert not status_of_session(mine, 'a1b3')
    assert not status_of_session(mine, 'a1b')  # a prefix of the session is another one
    assert not status_of_session(status_values(tracker, 'zz'), 'a1b2')
    missing = dict(mine)
    del missing['session']
    assert not status_of_session(missing, 'a1b2')
    no_run = dict(mine)
    del no_run['run']
    assert not status_of_session(no_run, 'a1b2')
    # Both keys must match: a forged session key with another session's run does not.
    forged = dict(status_values(tracker, 'other'), session='a1b2')
    assert not status_of_session(forged, 'a1b2')
    forged = dict(mine, run=run_key('a1b2x', 1))
    assert not status_of_session(forged, 'a1b2')
    assert not status_of_session({}, 'a1b2')


# --- one source of joint states -------------------------------------------------------

def test_one_publisher_of_joint_states_is_no_error():
    assert several_sources(()) is None
    assert several_sources(('/sim_rig',)) is None


def test_two_processes_of_one_name_are_two_sources():
    # The incident: a stray sim_rig left running in the same domain.
    message = several_sources(('/sim_rig', '/sim_rig'))
    assert message is not None and '/sim_rig x2' in message


def test_two_publishers_of_joint_states_are_an_error_naming_both(paper_config):
    message = several_sources(('/sim_rig', '/encoder_driver'))
    assert '/encoder_driver' in message and '/sim_rig' in message
    config = paper_config('paper_sim_stable')
    tracker, _ = run_config(config, 8.0, command_at=0.5)
    assert level_and_message(tracker)[0] is Level.OK
    assert level_and_message(tracker, sources_error=message) == (Level.ERROR, message)


# --- the texts the monitor and analyze_bag share --------------------------------------

def test_the_mismatch_says_the_tensions_and_theta_d_when_known_and_asks_about_the_file():
    logged = mismatch_text(np.array([8.0, 7.4]), 0.2617993877991494)
    assert logged == ('tensions (8.0000, 7.4000) N do not balance at theta_d = 0.261799 rad '
                      'for this geometry: are all nodes on the same parameter file?')
    # The status says the same without the values, which change from setpoint to setpoint.
    assert mismatch_text() == ('the tensions do not balance at theta_d for this geometry: '
                               'are all nodes on the same parameter file?')
    assert level_and_message(ConvergenceTracker(1e-3, 0.5, 1e-3), mismatched=True) == (
        Level.ERROR, mismatch_text())


def test_the_settling_is_said_with_what_it_is_timed_from():
    assert settled_text(2.1504, SettlingFrom.COMMAND) == 'after 2.150 s from the command'
    assert settled_text(0.5, SettlingFrom.AFTER_LOSS) == \
        'after 0.500 s from the first joint state after lost samples'


def test_the_equilibria_are_listed_with_their_stability_and_the_limits_marked():
    found = [Equilibrium(-0.5, False, EquilibriumKind.INTERIOR, -1.0),
             Equilibrium(0.2618, True, EquilibriumKind.INTERIOR, 2.0),
             Equilibrium(1.5718, True, EquilibriumKind.JOINT_LIMIT, 1000.0)]
    assert equilibria_text(found) == \
        '-0.5000u, +0.2618s, +1.5718s (limit) rad (s stable, u unstable)'
    assert equilibria_text([]) == 'none'


def test_the_summary_of_a_command_lists_its_equilibria(paper_config):
    analysis = analyse(paper_config('paper_rig_stable'), with_stable_set=False)
    assert f'equilibria {equilibria_text(analysis.equilibria)}; basin ' in summary_line(analysis)
