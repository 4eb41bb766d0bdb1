"""
``analyze_bag``: a recorded run measured, compared with the model, and the rig fitted.

    ros2 run musculo_ros analyze_bag BAG [BAG ...] [--params-file FILE] [--joint-name NAME]
        [--fit inertia,viscosity[,zero_offset]] [--write-params OUT.yaml]
        [--out DIR] [--json]

Reads a rosbag2 bag (sqlite3 or mcap) of ``/joint_states`` and, where
recorded, ``/tension_setpoints`` and ``/theta_d`` (:mod:`musculo_ros.bag.reader`),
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
:func:`musculo_ros.core.fit.usable_samples`) are dropped with a
note. A fit shows its progress on a terminal.

Several bags are trials of one arrangement (the same theta_d and
tensions, one parameter file; anything else is refused, naming what
differs): a summary of each, one table, and with ``--fit`` one joint fit
(:func:`musculo_ros.core.fit.fit_rig`: one inertia, one viscosity and one
zero offset for all, each trial with its own start state), which
``--write-params`` writes. ``--out DIR`` then holds ``DIR/<bag>/`` of each
bag, ``overlay.png`` (theta(t) of every trial with the model: the joint
fit's, or else the file's) and ``joint_fit.json``; ``--json`` prints
``{"bags": [...], "joint_fit": ...}``.

The Python API for the demo: :func:`analyse_bag` and :func:`format_table`.
"""

import math
import os
import sys

from musculo_ros.bag.reader import read_run
from musculo_ros.core.config import config_from_file, config_from_parameters, \
    load_parameter_file
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.fit import (check_one_arrangement, fit_rig, FIT_UNITS, FitParameter,
                                  fitted_dynamics, parse_fit_names, trial_of)
from musculo_ros.core.monitor_rules import equilibria_text, settled_text
from musculo_ros.core.node_parameters import JOINT_NAME
from musculo_ros.core.observation import MonitorSettings
from musculo_ros.core.run_analysis import analyse_recording
from musculo_ros.core.vocabulary import RunState
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.output_files import (check_output_directory, check_output_file,
                                            json_text, NotJsonNumber, write_atomically)
from musculo_ros.tools.progress import progress_bar
import yaml

PROG = 'analyze_bag'
SUMMARY_FILE = 'analysis.json'
# Of several bags: theta(t) of every trial with the model, and the joint fit.
OVERLAY_FILE = 'overlay.png'
JOINT_FIT_FILE = 'joint_fit.json'


def analyse_bag(path, config=None, params_file=None, fit=(), joint_name=JOINT_NAME.default,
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


def analyse_bags(paths, params_file=None, fit=(), joint_name=JOINT_NAME.default,
                 fit_progress=None):
    """
    Read and analyse the bags at ``paths``; return ``(analyses, joint_fit)``.

    One bag is :func:`analyse_bag` (its fit, if asked, in its analysis;
    ``joint_fit`` None). Several must be trials of one arrangement
    (:func:`musculo_ros.core.fit.check_one_arrangement`); with ``fit``
    they are fitted together, and ``joint_fit`` is that
    :class:`~musculo_ros.core.fit.FitResult`. Raises
    :class:`InvalidParameter` (one line) on bad input and RuntimeError,
    naming the bag, when the model cannot be integrated.
    """
    fit = tuple(FitParameter(name) for name in fit)
    joint = len(paths) > 1
    analyses = []
    for path in paths:
        try:
            analyses.append(analyse_bag(path, params_file=params_file, joint_name=joint_name,
                                        fit=() if joint else fit, fit_progress=fit_progress))
        except RuntimeError as error:
            raise RuntimeError(f'{path}: {error}') from None
    if not joint:
        return analyses, None
    check_one_arrangement(analyses)
    if not fit:
        return analyses, None
    first = analyses[0]
    try:
        joint_fit = fit_rig(first.geometry, first.dynamics, [trial_of(a) for a in analyses],
                            fit, progress=fit_progress)
    except RuntimeError as error:
        raise RuntimeError(f'the joint fit of {len(paths)} bags: {error}') from None
    return analyses, joint_fit


def fitted_parameters(config, fit, params_file=None):
    """
    Return the nested ``/**: ros__parameters`` document of the rig ``fit`` gives.

    Every rig parameter of ``config`` (the analysed case: its target and
    initial state those of the case, not of the run), with the fitted
    inertia and viscosity. A fitted zero offset z means the angle read is
    z too low: it goes into ``encoder.zero_offset`` (rad, the angle at zero
    counts), added to the value of ``params_file`` when that file gives
    one, and is otherwise left out (returned second) for the user to add
    to the encoder's own file.
    """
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


def write_parameter_file(path, config, fit, sources, params_file=None):
    """
    Write the parameter file of ``fit`` to ``path`` (never over an existing file).

    ``config`` is the analysed case, ``sources`` the bags fitted (one, or
    the trials of a joint fit).
    """
    document, unplaced = fitted_parameters(config, fit, params_file)
    every = '' if len(sources) == 1 else ' of every bag at once'
    header = [f'# Written by {PROG} from {", ".join(map(str, sources))}: inertia and viscosity '
              f'fitted to the recorded angle{every}.']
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


def bag_name(path):
    """Return the name of the bag at ``path``: its directory's or file's, as --out uses it."""
    return os.path.basename(os.path.normpath(os.fspath(path)))


def write_several(directory, analyses, joint_fit=None):
    """
    Write the results of several trials into ``directory``; return the paths.

    ``<bag>/`` of each bag (:func:`write_outputs`), :data:`OVERLAY_FILE`
    (:func:`write_overlay`) and, with a joint fit, :data:`JOINT_FIT_FILE`
    (its JSON).
    """
    written = []
    for analysis in analyses:
        written += write_outputs(os.path.join(directory, bag_name(analysis.source)), analysis)
    written.append(write_overlay(os.path.join(directory, OVERLAY_FILE), analyses, joint_fit))
    if joint_fit is not None:
        text = json_text(joint_fit_document(analyses, joint_fit), indent=1)
        try:
            written.append(write_atomically(os.path.join(directory, JOINT_FIT_FILE),
                                            lambda stream: stream.write(text)))
        except OSError as error:
            raise InvalidParameter('--out', f'cannot write into {directory}: '
                                            f'{error.strerror}') from None
    return written


def write_overlay(path, analyses, joint_fit=None):
    """
    Write theta(t) of every trial from its start, each with its model, to ``path``.

    The model is the joint fit's (its start state and parameters, drawn
    as the encoder reads it: less a fitted zero offset), or else each
    analysis's own (the parameter file's, from the recorded start).
    """
    from musculo_ros.tools import figures  # matplotlib only when figures are asked for
    offset = 0.0 if joint_fit is None else joint_fit.values.get(FitParameter.ZERO_OFFSET, 0.0)
    trials = []
    for k, analysis in enumerate(analyses):
        model = analysis.model_theta if joint_fit is None \
            else joint_fit.trials[k].model_theta - offset
        trials.append((bag_name(analysis.source), analysis.t, analysis.theta, analysis.model_t,
                       model))
    first = analyses[0]
    what = 'the joint fit' if joint_fit is not None else 'the parameter file'
    return figures.overlay_figure(path, trials, first.theta_d, first.theta_min, first.theta_max,
                                  title=f'{len(analyses)} trials, model of {what}')


def joint_fit_document(analyses, joint_fit):
    """Return the JSON-ready document of a joint fit: the bags and the fit."""
    return {'bags': [a.source for a in analyses], **joint_fit.as_dict()}


def build_parser():
    parser = OneLineParser(
        prog=PROG, description='Measure recorded runs of the rig (rosbag2, sqlite3 or mcap), '
                               'compare them with eq:peq, and fit inertia and viscosity.')
    parser.add_argument('bag', metavar='BAG', nargs='+',
                        help='the bag: a directory with metadata.yaml, or a .mcap or .db3 '
                             'file; several bags are trials of one arrangement, fitted '
                             'together')
    parser.add_argument('--params-file', default=None,
                        help="ROS 2 parameter file of the rig (default: the nodes' defaults)")
    parser.add_argument('--joint-name', default=JOINT_NAME.default,
                        help=f'joint of /joint_states to analyse (default {JOINT_NAME.default})')
    parser.add_argument('--fit', default=None, metavar='NAMES',
                        help='fit some of inertia (kg m^2), viscosity (N m s/rad), zero_offset '
                             '(rad), comma separated; of several bags, one fit of all')
    parser.add_argument('--write-params', default=None, metavar='OUT.yaml',
                        help='write the parameter file with the fitted values (needs --fit; '
                             'never overwrites)')
    parser.add_argument('--out', default=None, metavar='DIR',
                        help='write the summary (analysis.json) and figures into DIR; of '
                             'several bags, DIR/<bag>/ each, overlay.png and joint_fit.json')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def _check_arguments(args):
    """Refuse bad arguments and output paths before any bag is read; return the fit names."""
    fit = parse_fit_names(args.fit) if args.fit is not None else ()
    if args.write_params is not None:
        if not fit or fit == (FitParameter.ZERO_OFFSET,):
            raise InvalidParameter('--write-params', 'needs --fit with inertia or viscosity')
        check_output_file('--write-params', args.write_params, overwrite=False)
    if args.out is not None:
        check_output_directory('--out', args.out)
        if len(args.bag) > 1:
            seen = {}
            for path in args.bag:
                name = bag_name(path)
                if name in seen:
                    raise InvalidParameter('--out', f'bags {seen[name]} and {path} are both '
                                                    f'named {name}: their outputs would share '
                                                    f'{os.path.join(args.out, name)}')
                seen[name] = path
    return fit


def main(argv=None):
    args = build_parser().parse_args(argv)
    several = len(args.bag) > 1
    try:
        fit = _check_arguments(args)
        with progress_bar(unit=' integrations', description=f'{PROG} fit') as bar:
            def fit_progress(integrations, rms):
                bar.set_postfix_str(f'RMS deviation {rms:.3e} rad', refresh=False)
                bar.update(integrations - bar.n)
            analyses, joint_fit = analyse_bags(args.bag, params_file=args.params_file, fit=fit,
                                               joint_name=args.joint_name,
                                               fit_progress=fit_progress)
        if several:
            document = {'bags': [a.as_dict() for a in analyses],
                        'joint_fit': None if joint_fit is None else joint_fit.as_dict()}
        else:
            document = analyses[0].as_dict()
        json_text(document)  # nothing is written unless all of it is JSON
        # The files that may be replaced first, the one never replaced last.
        written = []
        if args.out is not None:
            written = (write_several(args.out, analyses, joint_fit) if several
                       else write_outputs(args.out, analyses[0]))
        if args.write_params is not None:
            fitted = joint_fit if several else analyses[0].fit
            write_parameter_file(args.write_params, analyses[0].config, fitted,
                                 [a.source for a in analyses], args.params_file)
    except InvalidParameter as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    except RuntimeError as error:  # the model could not be integrated (integration.simulate)
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 1
    except NotJsonNumber as error:
        print(f'{PROG}: error: {", ".join(args.bag)}: the summary cannot be written: {error}',
              file=sys.stderr)
        return 1
    if args.json:
        document['written_params'] = args.write_params
        document['written'] = written
        print(json_text(document))
    else:
        print('\n\n'.join(format_summary(a) for a in analyses))
        if several:
            print()
            print(format_table(analyses))
            if joint_fit is not None:
                print(format_joint_fit(analyses, joint_fit))
        for path in written + ([args.write_params] if args.write_params is not None else []):
            print(f'  wrote {path}')
    return 0


def format_joint_fit(analyses, joint_fit):
    """Return the lines of a joint fit: the shared parameters, then each trial's start."""
    fit = joint_fit
    lines = [f'joint fit of {len(analyses)} trials: one '
             + ', one '.join(str(name) for name in fit.names) + ' for all, a start state each']
    for name in fit.names:
        lines.append(f'  joint fit    {name.value:<12} = {fit.values[name]:.6g} '
                     f'+- {fit.errors[name]:.2g} {FIT_UNITS[name]} '
                     f'(from {fit.initial[name]:.4g})')
    for analysis, trial in zip(analyses, fit.trials):
        lines.append(f'  trial        {bag_name(analysis.source)}: theta(0) = '
                     f'{trial.start_theta:+.6f} +- {trial.start_errors[0]:.2g} rad, omega(0) = '
                     f'{trial.start_omega:+.4g} +- {trial.start_errors[1]:.2g} rad/s; deviation '
                     f'RMS {trial.rms_before:.3e} -> {trial.rms_after:.3e} rad, max '
                     f'{trial.max_before:.3e} -> {trial.max_after:.3e} rad')
    lines.append(f'  joint fit    deviation RMS {fit.rms_before:.3e} -> {fit.rms_after:.3e} '
                 f'rad, max {fit.max_before:.3e} -> {fit.max_after:.3e} rad '
                 f'({fit.evaluations} integrations{"" if fit.converged else ", NOT converged"})')
    lines += [f'  note         {warning}' for warning in fit.warnings]
    return '\n'.join(lines)


def _number(value, digits=4, unit=''):
    if value is None or not math.isfinite(value):
        return '-'
    return f'{value:.{digits}g}' + (f' {unit}' if unit else '')


def live_line(analysis):
    """Say what the live monitor said (its statuses in the bag) and whether the replay agrees."""
    live = analysis.live
    if live is None:
        return 'no status of the stability monitor in the bag: nothing to compare'
    said = live.state.value
    if live.state is RunState.CONVERGED:
        said += ' ' + settled_text(live.settling_time, live.settling_from)
    said += f' (run {live.session}/{live.run})'
    if analysis.live_explanation is not None:
        return said + '; the replay agrees, but ' + analysis.live_explanation
    if not analysis.live_differences:
        return said + '; the replay agrees'
    return said + '; the replay DIFFERS: ' + '; '.join(analysis.live_differences)


def format_summary(analysis):
    """Return the human-readable summary of one analysis."""
    a = analysis
    stability = a.stability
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
        f'  settling     {_number(a.settling_time, 4, "s")} by the monitor (|theta - theta_d| < '
        f'{a.monitor.tolerance:g} rad for {a.monitor.settle_window:g} s, from the '
        f'{a.timed_from.value}); step: {_number(a.step_settling_time, 4, "s")} into 2 % of '
        f'the step (+-{a.step_band:.3g} rad) for good',
        f'  overshoot    {a.overshoot:.4g} rad ({_number(a.overshoot_percent, 3)} % of the step)',
        f'  verdict      {a.verdict.value}'
        + (f', {a.ended_at.phrase}' if a.at_rest else '')
        + ('' if a.consistent else ', CONTRADICTING the prediction')
        + f' (prediction: {a.prediction})',
        f'  live         {live_line(a)}',
        f"  theory       P''(theta_d) = {stability.stiffness:+.5g} N m/rad "
        f'({stability.exact_verdict}); thm:sc interval '
        + ('empty' if interval is None else f'({interval[0]:+.4f}, {interval[1]:+.4f}) rad')
        + f', {"holds" if stability.theorem.holds else "does not hold"}; equilibria '
        + equilibria_text(stability.equilibria),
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
    """
    Return one table comparing several analyses (one row each), in SI units.

    ``settling s`` is the monitor's settling time (its band, from the
    onset) as replayed, ``live s`` the live monitor's (its last status in
    the bag), ``2 % s`` the step settling time; ``verdict`` is the
    replay's, ``live`` the live monitor's (``-``: no status in the bag).
    """
    labels = labels or [a.source for a in analyses]
    header = (f'{"run":<24} {"theta_d rad":>11} {"final err rad":>13} {"settling s":>10} '
              f'{"live s":>9} {"2 % s":>9} {"overshoot %":>11} {"verdict":>10} {"live":>10} '
              f'{"ended at":>11} '
              f'{"model RMS rad":>13} {"from":>8}')
    rows = [header, '-' * len(header)]
    for label, a in zip(labels, analyses):
        rows.append(
            f'{str(label)[-24:]:<24} {a.theta_d:>+11.5f} {a.final_error:>+13.3e} '
            f'{_number(a.settling_time, 4):>10} '
            f'{_number(None if a.live is None else a.live.settling_time, 4):>9} '
            f'{_number(a.step_settling_time, 4):>9} '
            f'{_number(a.overshoot_percent, 3):>11} {a.verdict.value:>10} '
            f'{"-" if a.live is None else a.live.state.value:>10} '
            f'{a.ended_at.value:>11} {a.model_rms:>13.3e} {a.timed_from.value.split()[0]:>8}')
    return '\n'.join(rows)


if __name__ == '__main__':
    sys.exit(main())
