"""
The paper's figures as PNGs: the rig (fig:target_system), P(theta) and theta(t) (fig:sim1 ...).

    python -m musculo_ros.tools.figures --params-file FILE [--out DIR] [--t-end S] [--json]

Three functions each write one PNG and return its path:

* :func:`potential_figure`: the potential P(theta) of section 4 for
  the commanded tensions over the joint range and a margin, with
  theta_d, every equilibrium (stable filled, unstable open, a rest on a
  joint limit of eq:peq as a triangle), the joint range and the set of
  theta_d that thm:sc guarantees (the left panels of fig:sim1, fig:sim2);
* :func:`motion_figure`: theta(t) with theta_d, the joint limits and a
  model prediction if given (the right panels; fig:exp1);
* :func:`overlay_figure`: theta(t) of several trials of one arrangement,
  each with its model (``analyze_bag BAG BAG ...``);
* :func:`rig_figure`: the rig to scale at theta_d and, lighter, at
  theta(0), from :mod:`musculo_ros.core.rig_layout` (fig:target_system).

:func:`paper_case_figures` draws all three for a parameter file's case,
theta(t) simulated from eq:peq with :func:`musculo_ros.core.integration.simulate`;
the command line above does that for one file (exit status 0, or 2 with
one line on bad input; ``--json`` prints the paths and the end state).

Sizes: one journal column, 3.5 in wide, at 300 dpi with 8 pt text:
:data:`PLOT_SIZE_PX` = 1050 x 900 px (3.5 x 3.0 in) for the two plots,
:data:`RIG_SIZE_PX` = 1050 x 1050 px (3.5 x 3.5 in) for the rig. The
figures are drawn on :class:`matplotlib.figure.Figure` with the Agg
canvas directly, and the style is set in an ``rc_context``: no pyplot,
no global state left behind. Units: theta in rad (degrees on the
secondary axis), t in s, P in mJ, the rig in mm.
"""

import json
import math
import os
import pathlib
import sys

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from musculo_ros.core.config import config_from_file
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.integration import simulate, TensionSchedule
from musculo_ros.core.model import commanded_tensions, potential
from musculo_ros.core.rig_layout import drawn_link_length, rig_layout
from musculo_ros.core.stability import equilibria as find_equilibria
from musculo_ros.core.stability import resolve_theta0, theorem_interval as guaranteed_interval
from musculo_ros.core.vocabulary import EquilibriumKind
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.output_files import write_atomically
import numpy as np

DPI = 300
PLOT_SIZE_IN = (3.5, 3.0)
RIG_SIZE_IN = (3.5, 3.5)
PLOT_SIZE_PX = (round(PLOT_SIZE_IN[0] * DPI), round(PLOT_SIZE_IN[1] * DPI))
RIG_SIZE_PX = (round(RIG_SIZE_IN[0] * DPI), round(RIG_SIZE_IN[1] * DPI))
FONT_SIZE_PT = 8
# The potential is drawn this share of the joint range beyond each limit.
POTENTIAL_MARGIN = 0.1

_STYLE = {
    'font.size': FONT_SIZE_PT, 'axes.titlesize': FONT_SIZE_PT, 'axes.labelsize': FONT_SIZE_PT,
    'xtick.labelsize': FONT_SIZE_PT, 'ytick.labelsize': FONT_SIZE_PT,
    'legend.fontsize': FONT_SIZE_PT, 'lines.linewidth': 1.0, 'axes.linewidth': 0.6,
    'xtick.major.width': 0.6, 'ytick.major.width': 0.6, 'legend.framealpha': 0.9,
    'savefig.dpi': DPI,
}
_MUSCLE_COLOURS = ('#1f5fa8', '#c0392b')
_LIMIT_SHADE = '#d9d9d9'
_THEOREM_SHADE = '#b9dfc3'
_TARGET_COLOUR = '#2a7f3f'
_MODEL_COLOUR = '#e07b00'
# The trials of an overlay, in turn (matplotlib's tab10 without its green, theta_d's).
_TRIAL_COLOURS = ('#1f77b4', '#d62728', '#9467bd', '#8c564b', '#e377c2', '#7f7f7f',
                  '#bcbd22', '#17becf', '#ff7f0e')


def _new_figure(size_in):
    figure = Figure(figsize=size_in, dpi=DPI, layout='constrained')
    FigureCanvasAgg(figure)
    return figure


def _save(figure, path):
    return write_atomically(path, lambda stream: figure.savefig(
        stream, dpi=DPI, format='png', pil_kwargs={'optimize': True}), binary=True)


def _check_path(path):
    if not os.fspath(path).endswith('.png'):
        raise InvalidParameter('path', f'must name a .png file, got {os.fspath(path)!r}')


def _check_range(theta_min, theta_max):
    if not (math.isfinite(theta_min) and math.isfinite(theta_max) and theta_min < theta_max):
        raise InvalidParameter('theta_max', f'must exceed theta_min, both finite, got '
                               f'[{theta_min}, {theta_max}] rad')


def _degrees_axis(axes, which):
    if which == 'x':
        secondary = axes.secondary_xaxis('top', functions=(np.degrees, np.radians))
        secondary.set_xlabel(r'$\theta$ [deg]')
    else:
        secondary = axes.secondary_yaxis('right', functions=(np.degrees, np.radians))
        secondary.set_ylabel(r'$\theta$ [deg]')
    return secondary


def potential_figure(path, geometry, tensions, theta_d, theta_min, theta_max, equilibria,
                     theorem_interval, title=None):
    """
    Write P(theta) = <q(theta) - q(theta_d), F> (section 4) of ``tensions`` F to ``path``.

    ``equilibria`` are :class:`~musculo_ros.core.stability.Equilibrium`
    objects (``stability.equilibria``), ``theorem_interval`` the (lo, hi)
    of ``stability.theorem_interval`` or None; angles in rad, tensions in
    N. Returns the path of the PNG (:data:`PLOT_SIZE_PX`).
    """
    _check_path(path)
    _check_range(theta_min, theta_max)
    margin = POTENTIAL_MARGIN * (theta_max - theta_min)
    low, high = theta_min - margin, theta_max + margin
    theta = np.linspace(low, high, 1201)
    tensions = np.asarray(tensions, dtype=float)
    with matplotlib.rc_context(_STYLE):
        figure = _new_figure(PLOT_SIZE_IN)
        axes = figure.add_subplot()
        handles = [Patch(color=_LIMIT_SHADE, label='outside joint range')]
        # Only targets inside the joint range matter: the grey goes over the green.
        if theorem_interval is not None and theorem_interval[0] < high \
                and theorem_interval[1] > low:
            axes.axvspan(max(theorem_interval[0], low), min(theorem_interval[1], high),
                         color=_THEOREM_SHADE, lw=0, zorder=0)
            handles.append(Patch(color=_THEOREM_SHADE, label=r'$\theta_d$ stable by thm:sc'))
        else:
            handles.append(Line2D([], [], color='none', label='thm:sc: no guarantee'))
        axes.axvspan(low, theta_min, color=_LIMIT_SHADE, lw=0, zorder=0.5)
        axes.axvspan(theta_max, high, color=_LIMIT_SHADE, lw=0, zorder=0.5)
        curve, = axes.plot(theta, 1e3 * potential(geometry, theta, theta_d, tensions),
                           color='black', label=r'$P(\theta)$')
        handles.insert(0, curve)
        handles.insert(1, axes.axvline(theta_d, color=_TARGET_COLOUR, ls='--', zorder=1.5,
                                       label=r'$\theta_d$'))
        handles.extend(_mark_equilibria(axes, geometry, theta_d, tensions, equilibria,
                                        low, high))
        axes.set_xlim(low, high)
        axes.set_xlabel(r'joint angle $\theta$ [rad]')
        axes.set_ylabel(r'potential $P(\theta)$ [mJ]')
        _degrees_axis(axes, 'x')
        return _finish(figure, axes, handles, title, path)


def _finish(figure, axes, handles, title, path):
    """Title, a legend of ``handles`` below the axes, and the PNG at ``path``."""
    if title:
        axes.set_title(title)
    figure.legend(handles=handles, loc='outside lower center', ncols=2, handlelength=1.5,
                  columnspacing=0.8)
    return _save(figure, path)


def _mark_equilibria(axes, geometry, theta_d, tensions, equilibria, low, high):
    styles = {
        (EquilibriumKind.INTERIOR, True): {'marker': 'o', 'color': 'black',
                                           'label': 'stable equilibrium'},
        (EquilibriumKind.INTERIOR, False): {'marker': 'o', 'color': 'white',
                                            'label': 'unstable equilibrium'},
        (EquilibriumKind.JOINT_LIMIT, True): {'marker': 'v', 'color': 'black',
                                              'label': 'rest on a limit (eq:peq)'},
    }
    shown = {}
    for equilibrium in equilibria:
        if not low <= equilibrium.theta <= high:
            continue
        key = (equilibrium.kind, bool(equilibrium.stable))
        style = styles.get(key, styles[(EquilibriumKind.INTERIOR, bool(equilibrium.stable))])
        value = 1e3 * float(potential(geometry, equilibrium.theta, theta_d, tensions))
        shown[key], = axes.plot(equilibrium.theta, value, linestyle='none', markersize=5,
                                markeredgecolor='black', markeredgewidth=0.8, zorder=5,
                                marker=style['marker'], color=style['color'],
                                label=style['label'])
    return [shown[key] for key in styles if key in shown]


def motion_figure(path, t, theta, theta_d, theta_min, theta_max, model_t=None,
                  model_theta=None, title=None, label='recorded'):
    """
    Write the joint angle theta(t) (rad, t in s) with theta_d and the joint limits to ``path``.

    ``model_t``, ``model_theta``: a model prediction to overlay (both or
    neither). ``label`` names the theta(t) curve in the legend ('recorded',
    'simulated (eq:peq)', ...). Returns the path of the PNG (:data:`PLOT_SIZE_PX`).
    """
    _check_path(path)
    _check_range(theta_min, theta_max)
    t, theta = _curve('theta', t, theta)
    if (model_t is None) != (model_theta is None):
        raise InvalidParameter('model_theta', 'model_t and model_theta go together: '
                               'give both or neither')
    if model_t is not None:
        model_t, model_theta = _curve('model_theta', model_t, model_theta)
    low, high = _angle_range(theta_d, theta_min, theta_max,
                             [theta] + ([model_theta] if model_theta is not None else []))
    with matplotlib.rc_context(_STYLE):
        figure = _new_figure(PLOT_SIZE_IN)
        axes = figure.add_subplot()
        axes.axhspan(low, theta_min, color=_LIMIT_SHADE, lw=0)
        axes.axhspan(theta_max, high, color=_LIMIT_SHADE, lw=0)
        handles = [axes.plot(t, theta, color='black', label=rf'$\theta(t)$ {label}')[0]]
        if model_t is not None:
            handles.append(axes.plot(model_t, model_theta, color=_MODEL_COLOUR, ls=':', lw=1.4,
                                     label='model')[0])
        handles.append(axes.axhline(theta_d, color=_TARGET_COLOUR, ls='--', zorder=1.5,
                                    label=r'$\theta_d$'))
        handles.append(Patch(color=_LIMIT_SHADE, label='outside joint range'))
        axes.set_ylim(low, high)
        axes.set_xlim(float(t[0]), float(t[-1]))
        axes.set_xlabel(r'time $t$ [s]')
        axes.set_ylabel(r'joint angle $\theta$ [rad]')
        _degrees_axis(axes, 'y')
        return _finish(figure, axes, handles, title, path)


def overlay_figure(path, trials, theta_d, theta_min, theta_max, title=None):
    """
    Write theta(t) of several trials, each with its model, with theta_d and the limits.

    ``trials`` are ``(label, t, theta, model_t, model_theta)`` each (s from
    the trial's start, rad; the model both or neither None): one colour a
    trial, the recorded angle solid, its model dotted over it. Returns the
    path of the PNG (:data:`PLOT_SIZE_PX`).
    """
    _check_path(path)
    _check_range(theta_min, theta_max)
    if not trials:
        raise InvalidParameter('trials', 'needs at least one trial to draw')
    curves = []
    for k, (label, t, theta, model_t, model_theta) in enumerate(trials):
        name = f'trials[{k}]'
        if (model_t is None) != (model_theta is None):
            raise InvalidParameter(name, 'model_t and model_theta go together: '
                                         'give both or neither')
        model = None if model_t is None else _curve(f'{name} model_theta', model_t, model_theta)
        curves.append((str(label), *_curve(name, t, theta), model))
    low, high = _angle_range(theta_d, theta_min, theta_max, [c[2] for c in curves]
                             + [c[3][1] for c in curves if c[3] is not None])
    with matplotlib.rc_context(_STYLE):
        figure = _new_figure(PLOT_SIZE_IN)
        axes = figure.add_subplot()
        axes.axhspan(low, theta_min, color=_LIMIT_SHADE, lw=0)
        axes.axhspan(theta_max, high, color=_LIMIT_SHADE, lw=0)
        handles = []
        for k, (label, t, theta, model) in enumerate(curves):
            colour = _TRIAL_COLOURS[k % len(_TRIAL_COLOURS)]
            handles.append(axes.plot(t, theta, color=colour, label=label)[0])
            if model is not None:
                axes.plot(model[0], model[1], color=_MODEL_COLOUR, ls=':', lw=1.4,
                          label=f'model of {label}')
        if any(c[3] is not None for c in curves):
            handles.append(Line2D([], [], color=_MODEL_COLOUR, ls=':', lw=1.4, label='model'))
        handles.append(axes.axhline(theta_d, color=_TARGET_COLOUR, ls='--', zorder=1.5,
                                    label=r'$\theta_d$'))
        handles.append(Patch(color=_LIMIT_SHADE, label='outside joint range'))
        axes.set_ylim(low, high)
        axes.set_xlim(min(float(c[1][0]) for c in curves), max(float(c[1][-1]) for c in curves))
        axes.set_xlabel(r'time $t$ [s] from the start')
        axes.set_ylabel(r'joint angle $\theta$ [rad]')
        _degrees_axis(axes, 'y')
        return _finish(figure, axes, handles, title, path)


def _angle_range(theta_d, theta_min, theta_max, curves):
    """Return the (low, high) rad of a theta(t) plot: the curves, theta_d and the limits."""
    lows = [theta_min, theta_d] + [float(np.min(c)) for c in curves]
    highs = [theta_max, theta_d] + [float(np.max(c)) for c in curves]
    pad = 0.08 * (max(highs) - min(lows))
    return min(lows) - pad, max(highs) + pad


def _curve(name, t, theta):
    t = np.asarray(t, dtype=float).ravel()
    theta = np.asarray(theta, dtype=float).ravel()
    if t.size < 2 or t.size != theta.size:
        raise InvalidParameter(name, f'needs as many angles as times, at least 2; got '
                               f'{theta.size} angles for {t.size} times')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(theta))):
        raise InvalidParameter(name, 'times and angles must be finite')
    if np.any(np.diff(t) < 0.0):
        raise InvalidParameter(name, 'times must not decrease')
    return t, theta


def rig_figure(path, geometry, theta_d, theta0, title=None, link_length=None):
    """
    Write the rig drawn to scale (mm) at ``theta_d`` and, lighter, at ``theta0`` to ``path``.

    Base, link, virtual links, routing points P_ij and both muscle paths,
    positioned by :func:`musculo_ros.core.rig_layout.rig_layout`.
    ``link_length`` (m) is where the link is drawn to; by default
    :func:`musculo_ros.core.rig_layout.drawn_link_length`. Returns the path of
    the PNG (:data:`RIG_SIZE_PX`).
    """
    _check_path(path)
    if link_length is None:
        link_length = drawn_link_length(geometry)
    if not (math.isfinite(link_length) and link_length > 0.0):
        raise InvalidParameter('link_length', f'must be a positive length in m, got '
                               f'{link_length}')
    with matplotlib.rc_context(_STYLE):
        figure = _new_figure(RIG_SIZE_IN)
        axes = figure.add_subplot()
        start = rig_layout(geometry, theta0)
        target = rig_layout(geometry, theta_d)
        _draw_base(axes, target)
        _draw_pose(axes, start, link_length, alpha=0.3)
        handles = _draw_pose(axes, target, link_length, alpha=1.0)
        _label_points(axes, target)
        handles.append(Line2D([], [], color='black', lw=2.2,
                              label=rf'$\theta_d$ = {theta_d:.4g} rad'))
        handles.append(Line2D([], [], color='black', lw=2.2, alpha=0.3,
                              label=rf'$\theta(0)$ = {theta0:.4g} rad'))
        axes.set_aspect('equal', adjustable='datalim')
        axes.margins(0.08)
        axes.set_xlabel(r'$x$ [mm]')
        axes.set_ylabel(r'$y$ [mm]')
        return _finish(figure, axes, handles, title, path)


def _mm(points):
    return 1e3 * np.asarray(points)


def _draw_base(axes, layout):
    base = _mm(np.stack([layout.joint, layout.base_end]))
    axes.plot(base[:, 0], base[:, 1], color='#555555', lw=3.0, solid_capstyle='round',
              zorder=2)
    axes.annotate('base', _mm(0.5 * layout.base_end), xytext=(0, -4),
                  textcoords='offset points', ha='center', va='top')
    for muscle in range(2):
        mount = _mm(np.stack([layout.base_feet[muscle],
                              layout.routing_points[muscle, 0]]))
        axes.plot(mount[:, 0], mount[:, 1], color='#888888', lw=0.6, ls='--', zorder=1)
    axes.plot(0.0, 0.0, marker='o', markersize=6, color='white', markeredgecolor='black',
              zorder=6)


def _draw_pose(axes, layout, link_length, alpha):
    link = _mm(np.stack([layout.joint, layout.link_end(link_length)]))
    axes.plot(link[:, 0], link[:, 1], color='black', lw=2.2, solid_capstyle='round',
              alpha=alpha, zorder=3)
    for muscle in range(2):
        mount = _mm(np.stack([layout.link_feet[muscle], layout.routing_points[muscle, 2]]))
        axes.plot(mount[:, 0], mount[:, 1], color='black', lw=0.6, alpha=alpha, zorder=3)
    ends = _mm(layout.virtual_link_ends())
    virtual, = axes.plot(ends[:, 0], ends[:, 1], color='#7a4fa0', lw=1.0, ls='-.',
                         alpha=alpha, zorder=3, label=r'virtual links $\ell_1$, $\ell_2$')
    handles = []
    for muscle in (1, 2):
        points = _mm(layout.muscle_path(muscle))
        line, = axes.plot(points[:, 0], points[:, 1], color=_MUSCLE_COLOURS[muscle - 1],
                          lw=1.2, marker='o', markersize=3.2, alpha=alpha, zorder=4,
                          label=f'muscle {muscle}')
        handles.append(line)
    handles.append(virtual)
    return handles


def _label_points(axes, layout):
    # Each label sits away from the joint, so that none covers the drawing.
    for muscle in (1, 2):
        for j, point in enumerate(layout.muscle_path(muscle), start=1):
            direction = np.asarray(point, dtype=float)
            norm = np.hypot(*direction)
            offset = 8.0 * direction / norm if norm > 0.0 else np.array([0.0, 8.0])
            axes.annotate(rf'$P_{{{muscle}{j}}}$', _mm(point), xytext=tuple(offset),
                          textcoords='offset points', ha='center', va='center',
                          color=_MUSCLE_COLOURS[muscle - 1])
    axes.annotate('joint', _mm(layout.joint), xytext=(-5, -4), textcoords='offset points',
                  ha='right', va='top')


def simulate_motion(config, tensions, t_end, sample_period):
    """
    Return ``(t, theta)`` of eq:peq from ``config``'s theta0, omega0 under constant ``tensions``.

    Sampled every ``sample_period`` s from 0 to ``t_end`` s by
    :func:`musculo_ros.core.integration.simulate` (the step input of the
    paper: the tensions act from t = 0).
    """
    if not (math.isfinite(t_end) and t_end > 0.0):
        raise InvalidParameter('t_end', f'must be a positive time in s, got {t_end}')
    if not (math.isfinite(sample_period) and 0.0 < sample_period <= t_end):
        raise InvalidParameter('sample_period', f'must lie in (0, t_end] s, got {sample_period}')
    times = np.linspace(0.0, t_end, int(round(t_end / sample_period)) + 1)
    motion = simulate(config.geometry, config.dynamics, TensionSchedule.constant(tensions, 0.0),
                      times, config.theta0, config.omega0)
    return times, motion.theta[0]


def paper_case_figures(out_dir, config, name='case', t_end=10.0, sample_period=1e-3):
    """
    Draw the potential, the motion and the rig of ``config`` (a RigConfig) into ``out_dir``.

    The tensions are those the commander applies, v(theta_d) with
    ``control.muscle1_tension`` on muscle 1; theta(t) is simulated from
    eq:peq (:func:`simulate_motion`). The files are
    ``<name>_potential.png``, ``<name>_motion.png`` and ``<name>_rig.png``.
    Returns a dict: ``paths`` (by figure), ``tensions`` (N), ``t`` and
    ``theta`` (the simulated motion, s and rad).
    """
    out = pathlib.Path(out_dir)
    geometry, dynamics = config.geometry, config.dynamics
    tensions = commanded_tensions(geometry, config.theta_d, config.control.muscle1_tension,
                                  config.control.max_tension)
    found = find_equilibria(geometry, tensions, dynamics.theta_min, dynamics.theta_max,
                            dynamics.penalty_epsilon)
    interval = guaranteed_interval(geometry, resolve_theta0(geometry, config.analysis_theta0))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InvalidParameter('out_dir', f'cannot create {out}: {error.strerror}') from None
    t, theta = simulate_motion(config, tensions, t_end, sample_period)
    paths = {
        'potential': potential_figure(
            out / f'{name}_potential.png', geometry, tensions, config.theta_d,
            dynamics.theta_min, dynamics.theta_max, found, interval,
            title=f'{name}: potential of $v(\\theta_d)$'),
        'motion': motion_figure(
            out / f'{name}_motion.png', t, theta, config.theta_d, dynamics.theta_min,
            dynamics.theta_max, title=f'{name}: motion from $\\theta(0)$ = '
                                      f'{config.theta0:.4g} rad',
            label='simulated (eq:peq)'),
        'rig': rig_figure(out / f'{name}_rig.png', geometry, config.theta_d, config.theta0,
                          title=f'{name}: the rig to scale'),
    }
    return {'paths': paths, 'tensions': [float(x) for x in tensions], 't': t, 'theta': theta}


def build_parser():
    parser = OneLineParser(
        prog='python -m musculo_ros.tools.figures',
        description="The paper's figures (rig, potential P(theta), motion theta(t)) of a "
                    'parameter file, as PNGs.')
    parser.add_argument('--params-file', required=True, help='ROS 2 parameter file of the case')
    parser.add_argument('--out', default='.', metavar='DIR',
                        help='directory for <case>_potential.png, <case>_motion.png and '
                             '<case>_rig.png (default: the current directory)')
    parser.add_argument('--t-end', type=float, default=10.0, metavar='S',
                        help='simulated seconds of theta(t) (default 10)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    name = pathlib.Path(args.params_file).stem
    try:
        if not (math.isfinite(args.t_end) and 0.0 < args.t_end <= 1000.0):
            raise InvalidParameter('--t-end', f'must lie in (0, 1000] s, got {args.t_end}')
        config = config_from_file(args.params_file)
        result = paper_case_figures(args.out, config, name=name, t_end=args.t_end)
    except InvalidParameter as error:
        print(f'figures: error: {error}', file=sys.stderr)
        return 2
    except OSError as error:
        print(f'figures: error: --out: cannot write into {args.out}: {error.strerror}',
              file=sys.stderr)
        return 2
    theta = result['theta']
    document = {
        'params_file': args.params_file, 'figures': result['paths'],
        'theta_d': config.theta_d, 'tensions': result['tensions'], 't_end': args.t_end,
        'theta_end': float(theta[-1]), 'theta_lowest': float(theta.min()),
        'theta_highest': float(theta.max()),
    }
    if args.json:
        print(json.dumps(document))
    else:
        print(f'figures: {name}: theta(t_end = {args.t_end:g} s) = {theta[-1]:.6f} rad '
              f'(theta_d = {config.theta_d:.6f} rad); wrote '
              + ', '.join(result['paths'].values()))
    return 0


if __name__ == '__main__':
    sys.exit(main())
