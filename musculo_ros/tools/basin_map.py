"""
``basin_map``: the starting angles and velocities from which the rig reaches theta_d.

    ros2 run musculo_ros basin_map --params-file FILE [--theta-d RAD] [--grid N M]
        [--omega-max RAD_S] [--t-end S] [--out FILE.png] [--json] [--force]
    ros2 run musculo_ros basin_map --params-file FILE --epsilon-study [--t-end S] [--json]

Simulates the penalised equation eq:peq from an N x M grid of initial
states (theta over the joint range, omega in [-omega_max, omega_max])
under the tensions the commander would apply, and classifies where each
trajectory ends, by the monitor's own rule
(:func:`musculo_ros.core.basin_rules.resting_place`). The figure shows the
places in the phase plane, with the monitor's energy estimate of the
basin drawn over them and theta_d and the equilibria marked; ``--json``
prints the count of each place and ``fraction``, the share of the grid
that reaches theta_d. Exit status 0, or 2 with one line on bad input
(``--out`` is checked before the simulation starts).

The grid runs in chunks of about a quarter of a second
(:func:`musculo_ros.core.batch.integrate_in_chunks`): SIGINT or SIGTERM
ends it within one chunk (status 128 + the signal, as every tool), and
on a terminal a progress bar shows once it has taken 2 s. A grid of more
than :data:`MAX_WORK` trajectory-seconds (N M t_end) is refused unless
``--force``.

``--epsilon-study`` instead integrates the case from its theta0 for
epsilon = 1e-2 ... 1e-6 and prints, for each, the deepest penetration
beyond a limit, the sup-norm difference from the previous epsilon, the
observed order of convergence and what the link does at the wall
(:mod:`musculo_ros.core.penalty_limit`): the numerical side of the
paper's remark that theta^epsilon converges to the solution of an
obstacle problem as epsilon -> 0.
"""

import dataclasses
import math
import sys
import time

from musculo_ros.core.basin import basin_grid, CODES, PLACES
from musculo_ros.core.basin_rules import below_barrier
from musculo_ros.core.config import config_from_file
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import commanded_tensions
from musculo_ros.core.penalty_limit import epsilon_study
from musculo_ros.core.stability import analyse
from musculo_ros.core.vocabulary import RestingPlace
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.output_files import check_output_file, json_text, write_atomically
from musculo_ros.tools.progress import progress_bar
import numpy as np

# The most work (trajectories times simulated seconds, N M t_end) run without
# --force: 25 times the default grid, a 1000 x 1000 grid of 10 s. The paper's
# stable rig took 0.35 to 0.57 ms a trajectory of 10 s on two loaded cores here
# (6 to 10 minutes for this limit), the unstable one, whose link meets its
# limits, about ten times more.
MAX_WORK = 1e7

PROG = 'basin_map'
_COLOURS = {RestingPlace.THETA_D: '#4c9f70', RestingPlace.EQUILIBRIUM: '#e0a458',
            RestingPlace.JOINT_LIMIT: '#c8553d', RestingPlace.MOVING: '#bdbdbd',
            RestingPlace.ELSEWHERE: '#8e8cc2', RestingPlace.UNKNOWN: '#303030'}
_LABELS = {RestingPlace.THETA_D: r'reaches $\theta_d$',
           RestingPlace.EQUILIBRIUM: 'another equilibrium',
           RestingPlace.JOINT_LIMIT: 'a joint limit', RestingPlace.MOVING: 'still moving',
           RestingPlace.ELSEWHERE: 'at rest at no equilibrium',
           RestingPlace.UNKNOWN: 'not known (NaN)'}


def build_parser():
    parser = OneLineParser(
        prog='basin_map', description='Simulated basin of theta_d in the phase plane.')
    parser.add_argument('--params-file', required=True, help='ROS 2 parameter file of the case')
    parser.add_argument('--theta-d', type=float, default=None, metavar='RAD',
                        help='target angle in rad (default: theta_d of the file)')
    parser.add_argument('--grid', type=int, nargs=2, default=(200, 200), metavar=('N', 'M'),
                        help='N angles by M velocities (default 200 200)')
    parser.add_argument('--omega-max', type=float, default=5.0, metavar='RAD_S',
                        help='velocities span [-omega_max, omega_max] rad/s (default 5)')
    parser.add_argument('--t-end', type=float, default=10.0, metavar='S',
                        help='simulated seconds per trajectory (default 10)')
    parser.add_argument('--out', default=None, metavar='FILE.png', help='write the figure')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    parser.add_argument('--epsilon-study', action='store_true',
                        help='the limit epsilon -> 0 from theta0 instead of a map')
    parser.add_argument('--force', action='store_true',
                        help=f'run a grid of more than {MAX_WORK:.0e} trajectory-seconds '
                             '(N M t_end)')
    return parser


def _check(args):
    if args.theta_d is not None and not math.isfinite(args.theta_d):
        raise InvalidParameter('--theta-d', f'must be finite, got {args.theta_d}')
    if min(args.grid) < 2 or max(args.grid) > 4000:
        raise InvalidParameter('--grid', f'N and M must lie in [2, 4000], got {args.grid}')
    if not (math.isfinite(args.omega_max) and args.omega_max > 0.0):
        raise InvalidParameter('--omega-max', f'must be positive, got {args.omega_max}')
    if not (math.isfinite(args.t_end) and 0.0 < args.t_end <= 1000.0):
        raise InvalidParameter('--t-end', f'must lie in (0, 1000] s, got {args.t_end}')
    if args.out is not None:
        if not args.out.endswith('.png'):
            raise InvalidParameter('--out', f'must name a .png file, got {args.out}')
        check_output_file('--out', args.out)
    work = args.grid[0] * args.grid[1] * args.t_end
    if work > MAX_WORK and not args.force and not args.epsilon_study:
        raise InvalidParameter('--grid', f'{args.grid[0]} x {args.grid[1]} states of '
                                         f'{args.t_end:g} s are {work:.2g} trajectory-seconds, '
                                         f'more than the limit of {MAX_WORK:.0e} (minutes to '
                                         'hours on two cores): pass --force to run them')


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        _check(args)
        config = config_from_file(args.params_file, theta_d=args.theta_d)
        tensions = commanded_tensions(config.geometry, config.theta_d,
                                      config.control.muscle1_tension, config.control.max_tension)
        analysis = analyse(config, tensions=tensions, with_stable_set=False)
    except InvalidParameter as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    if args.epsilon_study:
        return _epsilon_study(config, analysis, args)
    start = time.perf_counter()
    with progress_bar(args.grid[0] * args.grid[1], unit='trajectories',
                      description=PROG) as bar:
        result = basin_grid(config, analysis, tuple(args.grid), args.omega_max, args.t_end,
                            progress=lambda done: bar.update(done - bar.n))
    elapsed = time.perf_counter() - start
    if args.out is not None:
        try:
            draw(config, analysis, result, args.out)
        except OSError as error:
            print(f'{PROG}: error: --out: cannot write {args.out}: {error.strerror}',
                  file=sys.stderr)
            return 2
    document = {
        'params_file': args.params_file, 'theta_d': analysis.theta_d,
        'tensions': list(analysis.tensions), 'grid': list(args.grid),
        'omega_max': args.omega_max, 't_end': args.t_end, 'counts': result.counts(),
        'fraction': result.fraction, 'figure': args.out, 'seconds': elapsed,
        'evaluations_median': float(np.median(result.evaluations)),
    }
    if args.json:
        print(json_text(document))
    else:
        counts = ', '.join(f'{name} {count}' for name, count in result.counts().items())
        print(f'basin_map: theta_d = {analysis.theta_d:.6f} rad, {args.grid[0]} x '
              f'{args.grid[1]} states over {args.t_end:g} s: {counts}; fraction reaching '
              f'theta_d {result.fraction:.4f} ({elapsed:.1f} s)'
              + (f'; figure {args.out}' if args.out else ''))
    return 0


def _epsilon_study(config, analysis, args):
    runs = epsilon_study(config, analysis.tensions, t_end=args.t_end)
    if args.json:
        print(json_text({'params_file': args.params_file, 'theta0': config.theta0,
                         't_end': args.t_end,
                         'runs': [{k: (None if isinstance(v, float) and math.isnan(v) else v)
                                   for k, v in dataclasses.asdict(run).items()}
                                  for run in runs]}))
        return 0
    print(f'basin_map: the limit epsilon -> 0 of eq:peq from theta0 = {config.theta0:.6f} rad '
          f'over {args.t_end:g} s ({args.params_file})')
    print(f'{"epsilon":>9} {"penetration":>12} {"sup |d theta|":>14} {"order":>6} '
          f'{"contacts":>8} {"restitution":>11} {"1st contact":>12} {"steps":>7}')
    for run in runs:
        print(f'{run.epsilon:9.0e} {run.penetration:12.3e} {_e(run.sup_difference):>14} '
              f'{_f(run.order):>6} {run.contacts:8d} {_f(run.restitution, 4):>11} '
              f'{_e(run.contact_time, "s"):>12} {run.steps:7d}')
    return 0


def _e(value, unit='rad'):
    return '-' if math.isnan(value) else f'{value:.3e}' + (' s' if unit == 's' else '')


def _f(value, digits=2):
    return '-' if math.isnan(value) else f'{value:.{digits}f}'


def draw(config, analysis, result, path):
    """Write the phase-plane figure of ``result`` to ``path`` (PNG)."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch
    import matplotlib.pyplot as plt

    colours = ListedColormap([_COLOURS[place] for place in PLACES])
    norm = BoundaryNorm(np.arange(len(PLACES) + 1) - 0.5, len(PLACES))
    figure, axes = plt.subplots(figsize=(6.4, 4.4), dpi=150, layout='constrained')
    axes.pcolormesh(result.theta, result.omega, result.classes, cmap=colours, norm=norm,
                    shading='nearest', rasterized=True)
    theta_grid, omega_grid = np.meshgrid(np.linspace(result.theta[0], result.theta[-1], 400),
                                         np.linspace(result.omega[0], result.omega[-1], 400))
    estimate = below_barrier(analysis, config.geometry, config.dynamics, theta_grid,
                             omega_grid)
    # Every place has its entry but UNKNOWN (a NaN end state), which is rare.
    handles = [Patch(color=_COLOURS[place], label=_LABELS[place]) for place in PLACES
               if place is not RestingPlace.UNKNOWN
               or np.any(result.classes == CODES[place])]
    if estimate.all():
        handles.append(plt.Line2D([], [], color='none', label='energy estimate: all of it'))
    elif estimate.any():
        axes.contour(theta_grid, omega_grid, estimate.astype(float), levels=[0.5],
                     colors='black', linewidths=1.2)
        handles.append(plt.Line2D([], [], color='black', label='energy estimate'))
    for equilibrium in analysis.equilibria:
        is_target = abs(equilibrium.theta - analysis.theta_d) < 1e-9
        axes.plot(equilibrium.theta, 0.0, marker='*' if is_target else 'o',
                  markersize=11 if is_target else 6, color='black' if is_target else 'white',
                  markeredgecolor='black', linestyle='none')
    handles.append(plt.Line2D([], [], marker='*', color='black', linestyle='none',
                              markersize=10, label=r'$\theta_d$'))
    handles.append(plt.Line2D([], [], marker='o', color='white', markeredgecolor='black',
                              linestyle='none', label='other equilibria'))
    axes.set_xlabel(r'initial angle $\theta(0)$ [rad]')
    axes.set_ylabel(r'initial velocity $\dot\theta(0)$ [rad/s]')
    axes.set_title(rf'Basin of $\theta_d$ = {analysis.theta_d:.4f} rad after '
                   f'{result.t_end:g} s: {100 * result.fraction:.1f} % of the grid',
                   fontsize=10)
    axes.legend(handles=handles, fontsize=7, loc='upper right', framealpha=0.9)
    try:
        write_atomically(path, lambda stream: figure.savefig(stream, format='png'), binary=True)
    finally:
        plt.close(figure)


if __name__ == '__main__':
    sys.exit(main())
