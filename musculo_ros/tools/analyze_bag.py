"""
``analyze_bag``: a recorded run measured, compared with the model, and the rig fitted.

    ros2 run musculo_ros analyze_bag BAG [--params-file FILE] [--joint-name NAME]
        [--fit inertia,viscosity[,zero_offset]] [--write-params OUT.yaml]
        [--out DIR] [--json]

Reads a rosbag2 bag (sqlite3 or mcap) of ``/joint_states`` and, where
recorded, ``/tension_setpoints`` and ``/theta_d`` (:mod:`musculo_ros.tools.bags`),
and reports the run (:mod:`musculo_ros.core.run_analysis`): final error,
settling time, overshoot, the monitor's verdict, where the link came to
rest, and the deviation of eq:peq, re-simulated from the run's start
under the recorded tensions, from the record. ``--fit`` fits inertia,
viscosity and an encoder zero offset; ``--write-params`` writes the
parameter file with the fitted values. Exit status 0 on a report
(whatever its verdict), 2 with one line on bad input. Every output path
is checked before the bag is read; every file is written whole or not at
all (:mod:`musculo_ros.tools.output_files`), and the JSON is strict.
Joint states the analysis cannot use (non-finite, or beyond any rig:
:func:`musculo_ros.core.run_analysis.usable_samples`) are dropped with a
note. A fit shows its progress on a terminal.

The Python API for the demo: :func:`analyse_bag` and :func:`format_table`.
"""

import math
import os
import sys

from musculo_ros.core.config import config_from_file, config_from_parameters, \
    load_parameter_file
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.run_analysis import (analyse_recording, FIT_UNITS, FitParameter,
                                           fitted_dynamics, MonitorSettings, parse_fit_names)
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.bags import read_run
from musculo_ros.tools.output_files import (check_output_directory, check_output_file,
                                            json_text, NotJsonNumber, write_atomically)
from musculo_ros.tools.progress import progress_bar
import yaml

PROG = 'analyze_bag'
SUMMARY_FILE = 'analysis.json'


def analyse_bag(path, config=None, params_file=None, fit=(), joint_name='joint1',
                fit_progress=None):
    """
    Read the bag at ``path`` and return its :class:`BagAnalysis`.

    The rig is ``config`` (a RigConfig), or else the case of
    ``params_file``, or else the nodes' defaults; the monitor's parameters
    (``tolerance``, ``settle_window`` ...) come from ``params_file`` where
    it gives them. ``fit``: :class:`FitParameter` names to fit (none: no fit);
    ``fit_progress(integrations, rms)`` hears of each integration of the fit.
    Raises :class:`InvalidParameter` (one line) on bad input.
    """
    values = {} if params_file is None else load_parameter_file(params_file)
    if config is not None:
        source = 'given config' if params_file is None else str(params_file)
    elif params_file is not None:
        config, source = config_from_file(params_file), str(params_file)
    else:
        config = config_from_parameters({})
        source = 'defaults (config/paper_rig_stable.yaml)'
    settings = MonitorSettings.from_parameters(values)
    fit = tuple(FitParameter(name) for name in fit)
    recording = read_run(path, joint_name=joint_name)
    return analyse_recording(recording, config, settings, fit=fit, params_source=source,
                             fit_progress=fit_progress)


def fitted_parameters(analysis, params_file=None):
    """
    Return the nested ``/**: ros__parameters`` document of the fitted rig.

    Every rig parameter of the analysed case (its target and initial
    state those of the case, not of the run), with the fitted inertia and
    viscosity. A fitted zero offset z means the angle read is z too low:
    it goes into ``encoder.zero_offset`` (rad, the angle at zero counts),
    added to the value of ``params_file`` when that file gives one, and is
    otherwise left out (returned second) for the user to add to the
    encoder's own file.
    """
    fit = analysis.fit
    config = analysis.config
    flat = config.as_parameters()
    flat.update({f'dynamics.{k}': v for k, v in fitted_dynamics(config.dynamics, fit)
                 .__dict__.items()})
    unplaced = None
    if FitParameter.ZERO_OFFSET in fit.names:
        offset = fit.values[FitParameter.ZERO_OFFSET]
        given = load_parameter_file(params_file) if params_file else {}
        if 'encoder.zero_offset' in given:
            flat['encoder.zero_offset'] = float(given['encoder.zero_offset']) + offset
        else:
            unplaced = offset
    tree = {}
    for name, value in flat.items():
        node = tree
        *groups, leaf = name.split('.')
        for group in groups:
            node = node.setdefault(group, {})
        node[leaf] = value
    return {'/**': {'ros__parameters': tree}}, unplaced


def write_parameter_file(path, analysis, params_file=None):
    """Write the fitted parameter file to ``path`` (never over an existing file)."""
    document, unplaced = fitted_parameters(analysis, params_file)
    header = [f'# Written by {PROG} from {analysis.source}: inertia and viscosity fitted to '
              'the recorded angle.']
    if unplaced is not None:
        header.append(f'# Fitted encoder zero offset {unplaced:+.6g} rad: add it to '
                      'encoder.zero_offset of the encoder parameter file.')
    text = '\n'.join(header) + '\n' + yaml.safe_dump(document, sort_keys=False)
    try:
        # The file must load as the nodes load it before it takes the name.
        write_atomically(path, lambda stream: stream.write(text), overwrite=False,
                         check=config_from_file)
    except FileExistsError:
        raise InvalidParameter('--write-params', f'{path} exists: not overwritten') from None
    except OSError as error:
        raise InvalidParameter('--write-params',
                               f'cannot write {path}: {error.strerror}') from None
    return path


def write_outputs(directory, analysis):
    """
    Write the results of ``analysis`` into ``directory`` (created if needed); return the paths.

    ``analysis.json`` (what ``--json`` prints) and the three figures of
    :func:`write_figures`.
    """
    text = json_text(analysis.as_dict(), indent=1)
    try:
        os.makedirs(directory, exist_ok=True)
        summary = write_atomically(os.path.join(directory, SUMMARY_FILE),
                                   lambda stream: stream.write(text))
    except OSError as error:
        raise InvalidParameter('--out', f'cannot write into {directory}: '
                                        f'{error.strerror}') from None
    return [summary, *write_figures(directory, analysis)]


# The figures of a run, as the paper draws them: file name -> what it shows.
FIGURE_FILES = ('potential.png', 'motion.png', 'rig.png')


def write_figures(directory, analysis):
    """
    Write the paper's figures of ``analysis`` into ``directory``; return their paths.

    ``potential.png``: P(theta) of the commanded tensions with theta_d, the
    equilibria, the joint limits and the theorem's interval (the left
    panels of the paper's simulation figures); ``motion.png``: the recorded
    theta(t) with the model's prediction from the same start (the right
    panels); ``rig.png``: the rig to scale at theta_d and at theta(0)
    (fig. 1).
    """
    from musculo_ros.tools import figures  # matplotlib only when figures are asked for
    potential, motion, rig = (os.path.join(directory, name) for name in FIGURE_FILES)
    name = os.path.basename(os.path.normpath(analysis.source))
    return [
        figures.potential_figure(potential, analysis.geometry, analysis.tensions,
                                 analysis.theta_d, analysis.theta_min, analysis.theta_max,
                                 analysis.equilibria, analysis.theorem_interval,
                                 title=f'{name}: P(theta)'),
        figures.motion_figure(motion, analysis.t, analysis.theta, analysis.theta_d,
                              analysis.theta_min, analysis.theta_max,
                              model_t=analysis.model_t, model_theta=analysis.model_theta,
                              title=f'{name}: theta(t)'),
        figures.rig_figure(rig, analysis.geometry, analysis.theta_d, analysis.theta_start,
                           title=f'{name}: the rig'),
    ]


def build_parser():
    parser = OneLineParser(
        prog=PROG, description='Measure a recorded run of the rig (rosbag2, sqlite3 or mcap), '
                               'compare it with eq:peq, and fit inertia and viscosity.')
    parser.add_argument('bag', metavar='BAG', help='the bag: a directory with metadata.yaml, '
                                                   'or a .mcap or .db3 file')
    parser.add_argument('--params-file', default=None,
                        help="ROS 2 parameter file of the rig (default: the nodes' defaults)")
    parser.add_argument('--joint-name', default='joint1',
                        help='joint of /joint_states to analyse (default joint1)')
    parser.add_argument('--fit', default=None, metavar='NAMES',
                        help='fit some of inertia (kg m^2), viscosity (N m s/rad), zero_offset '
                             '(rad), comma separated')
    parser.add_argument('--write-params', default=None, metavar='OUT.yaml',
                        help='write the parameter file with the fitted values (needs --fit; '
                             'never overwrites)')
    parser.add_argument('--out', default=None, metavar='DIR',
                        help='write the summary (analysis.json) into DIR')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        fit = parse_fit_names(args.fit) if args.fit is not None else ()
        if args.write_params is not None:
            if not fit or fit == (FitParameter.ZERO_OFFSET,):
                raise InvalidParameter('--write-params',
                                       'needs --fit with inertia or viscosity')
            check_output_file('--write-params', args.write_params, overwrite=False)
        if args.out is not None:
            check_output_directory('--out', args.out)
        with progress_bar(unit=' integrations', description=f'{PROG} fit') as bar:
            def fit_progress(integrations, rms):
                bar.set_postfix_str(f'RMS deviation {rms:.3e} rad', refresh=False)
                bar.update(integrations - bar.n)
            analysis = analyse_bag(args.bag, params_file=args.params_file, fit=fit,
                                   joint_name=args.joint_name, fit_progress=fit_progress)
        document = analysis.as_dict()
        json_text(document)  # nothing is written unless all of it is JSON
        # The files that may be replaced first, the one never replaced last.
        written = write_outputs(args.out, analysis) if args.out is not None else []
        if args.write_params is not None:
            write_parameter_file(args.write_params, analysis, args.params_file)
    except InvalidParameter as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    except RuntimeError as error:  # the model could not be integrated (run_analysis.simulate)
        print(f'{PROG}: error: {args.bag}: {error}', file=sys.stderr)
        return 1
    except NotJsonNumber as error:
        print(f'{PROG}: error: {args.bag}: the summary cannot be written: {error}',
              file=sys.stderr)
        return 1
    if args.json:
        document['written_params'] = args.write_params
        document['written'] = written
        print(json_text(document))
    else:
        print(format_summary(analysis))
        for path in written + ([args.write_params] if args.write_params is not None else []):
            print(f'  wrote {path}')
    return 0


def _number(value, digits=4, unit=''):
    if value is None or not math.isfinite(value):
        return '-'
    return f'{value:.{digits}g}' + (f' {unit}' if unit else '')


def format_summary(analysis):
    """Return the human-readable summary of one analysis."""
    a = analysis
    stability = a.stability
    equilibria = ', '.join(f'{e.theta:+.4f}{"s" if e.stable else "u"}'
                           f'{" (limit)" if e.kind == "joint_limit" else ""}'
                           for e in stability.equilibria) or 'none'
    interval = stability.theorem.interval
    lines = [
        f'{PROG}: {a.source} ({a.storage}), joint {a.joint_name}; parameters: {a.params_source}',
        f'  target       theta_d = {a.theta_d:+.6f} rad (from {a.theta_d_source}); tensions '
        f'F = ({a.tensions[0]:.4f}, {a.tensions[1]:.4f}) N'
        + (f', {len(a.schedule.times)} setpoints in the command' if len(a.schedule.times) > 1
           else ''),
        f'  run          {len(a.t)} joint states over {a.duration:.3f} s, timed from the '
        f'{a.timed_from.value} (stamp {a.t_start:.6f} s); theta(0) = {a.theta_start:+.6f} rad, '
        f'omega(0) = {a.omega_start:+.4g} rad/s',
        f'  final        theta = {a.theta[-1]:+.6f} rad, error {a.final_error:+.3e} rad, '
        f'omega {a.omega[-1]:+.3e} rad/s ({"at rest" if a.at_rest else "still moving"})',
        f'  settling     {_number(a.settling_time, 4, "s")} into 2 % of the step '
        f'(+-{a.settling_band:.3g} rad) for good; monitor: '
        f'{_number(a.monitor_settling_time, 4, "s")} '
        f'(|theta - theta_d| < {a.monitor.tolerance:g} rad for {a.monitor.settle_window:g} s)',
        f'  overshoot    {a.overshoot:.4g} rad ({_number(a.overshoot_percent, 3)} % of the step)',
        f'  verdict      {a.verdict.value}'
        + (f', resting {a.ended_at.phrase}' if a.at_rest else '')
        + ('' if a.consistent else ', CONTRADICTING the prediction')
        + f' (prediction: {a.prediction})',
        f"  theory       P''(theta_d) = {stability.stiffness:+.5g} N m/rad "
        f'({stability.exact_verdict}); thm:sc interval '
        + ('empty' if interval is None else f'({interval[0]:+.4f}, {interval[1]:+.4f}) rad')
        + f', {"holds" if stability.theorem.holds else "does not hold"}; equilibria '
        f'{equilibria} rad (s stable, u unstable)',
        f'  model        eq:peq with I = {a.dynamics.inertia:.4g} kg m^2, mu = '
        f'{a.dynamics.viscosity:.4g} N m s/rad from theta(0): deviation RMS '
        f'{a.model_rms:.3e} rad, max {a.model_max:.3e} rad',
    ]
    if a.fit is not None:
        fit = a.fit
        for name in fit.names:
            lines.append(f'  fit          {name.value:<12} = {fit.values[name]:.6g} '
                         f'+- {fit.errors[name]:.2g} {FIT_UNITS[name]} '
                         f'(from {fit.initial[name]:.4g})')
        lines.append(f'  fit          start state theta(0) = {fit.start_theta:+.6f} '
                     f'+- {fit.start_errors[0]:.2g} rad, omega(0) = {fit.start_omega:+.4g} '
                     f'+- {fit.start_errors[1]:.2g} rad/s (fitted with them)')
        lines.append(f'  fit          deviation RMS {fit.rms_before:.3e} -> {fit.rms_after:.3e} '
                     f'rad, max {fit.max_before:.3e} -> {fit.max_after:.3e} rad '
                     f'({fit.evaluations} integrations'
                     f'{"" if fit.converged else ", NOT converged"})')
    lines += [f'  note         {note}' for note in a.notes]
    return '\n'.join(lines)


def format_table(analyses, labels=None):
    """Return one table comparing several analyses (one row each), in SI units."""
    labels = labels or [a.source for a in analyses]
    header = (f'{"run":<24} {"theta_d rad":>11} {"final err rad":>13} {"settling s":>10} '
              f'{"monitor s":>9} {"overshoot %":>11} {"verdict":>10} {"ended at":>11} '
              f'{"model RMS rad":>13} {"from":>8}')
    rows = [header, '-' * len(header)]
    for label, a in zip(labels, analyses):
        rows.append(
            f'{str(label)[-24:]:<24} {a.theta_d:>+11.5f} {a.final_error:>+13.3e} '
            f'{_number(a.settling_time, 4):>10} {_number(a.monitor_settling_time, 4):>9} '
            f'{_number(a.overshoot_percent, 3):>11} {a.verdict.value:>10} '
            f'{a.ended_at.value:>11} {a.model_rms:>13.3e} {a.timed_from.value.split()[0]:>8}')
    return '\n'.join(rows)


if __name__ == '__main__':
    sys.exit(main())
