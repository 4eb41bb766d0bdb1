"""
``stability_map``: where thm:sc, the exact criterion and the tensions allow theta_d.

    ros2 run musculo_ros stability_map --params-file FILE --sweep PARAM LO HI
        [--grid N M] [--out FILE.png] [--json]

Maps theta_d over the joint range of the file (x) against a geometry
parameter swept over [LO, HI] metres (y): PARAM is one field of
RigGeometry (L0, b1, b2, d1, d2, l1, l2, r1, r2, s1, s2) or several
joined by commas, set together to the same value (``d1,d2``: the pulley
placement of the experiment). Each cell is classified by
:mod:`musculo_ros.core.design_map`: guaranteed by thm:sc, stable by the
exact criterion only, unstable, infeasible (a tension <= 0 or above
control.max_tension) or an invalid geometry. The text output (or
``--json``) gives the share of each region and, at the file's theta_d,
the swept values for which it is stable; ``--json`` adds the stable
theta_d intervals for every swept value. Exit status 0, or 2 with one
line on bad input.
"""

import json
import sys
import time

from musculo_ros.core.config import config_from_file
from musculo_ros.core.design_map import (check_sweep, design_map, joint_range_angles, Region,
                                         runs)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.output_files import check_output_file, write_atomically
import numpy as np

_COLOURS = {Region.INVALID_GEOMETRY: '#ffffff', Region.TENSION_NOT_POSITIVE: '#8c8c8c',
            Region.TENSION_ABOVE_MAX: '#c9b3d9', Region.UNSTABLE: '#d6604d',
            Region.STABLE_EXACT: '#b8e186', Region.STABLE_THEOREM: '#1b7837'}
_LABELS = {Region.INVALID_GEOMETRY: 'invalid geometry (eq:assum1/2)',
           Region.TENSION_NOT_POSITIVE: r'infeasible: a tension $\leq 0$',
           Region.TENSION_ABOVE_MAX: 'infeasible: a tension > {max:g} N',
           Region.UNSTABLE: r"unstable: $P''(\theta_d) \leq 0$",
           Region.STABLE_EXACT: r"stable: $P''(\theta_d) > 0$ only",
           Region.STABLE_THEOREM: r'stable, guaranteed by thm:sc'}
_SYMBOLS = {'L0': 'L_0', 'l1': r'\ell_1', 'l2': r'\ell_2'}
# Column width of a two-column paper, in inches, and the resolution of the PNG.
FIGURE_SIZE = (3.5, 3.9)
FIGURE_DPI = 300
# The map keeps about a dozen N x M arrays: 2000 x 2000 took 0.8 GB with the figure.
MAX_GRID = 2000


def build_parser():
    parser = OneLineParser(
        prog='stability_map',
        description='Stability of theta_d across the joint range against a swept geometry '
                    "parameter: the paper's thm:sc, the exact criterion P''(theta_d) > 0, and "
                    'where the tensions are infeasible.')
    parser.add_argument('--params-file', required=True, help='ROS 2 parameter file of the case')
    parser.add_argument('--sweep', required=True, nargs=3, metavar=('PARAM', 'LO', 'HI'),
                        help='geometry parameter(s) to sweep, joined by commas to set several '
                             'to the same value (e.g. d1,d2), over [LO, HI] in m')
    parser.add_argument('--grid', type=int, nargs=2, default=(400, 400), metavar=('N', 'M'),
                        help='N target angles by M parameter values (default 400 400)')
    parser.add_argument('--out', default=None, metavar='FILE.png', help='write the figure')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def _parse_sweep(sweep):
    names = tuple(name.strip() for name in sweep[0].split(','))
    try:
        low, high = float(sweep[1]), float(sweep[2])
    except ValueError:
        raise InvalidParameter('--sweep', f'LO and HI must be numbers in m, got {sweep[1]!r}, '
                                          f'{sweep[2]!r}') from None
    try:
        check_sweep(names, low, high)
    except InvalidParameter as error:
        raise InvalidParameter('--sweep', error.reason) from None
    return names, low, high


def _check(args):
    if min(args.grid) < 2 or max(args.grid) > MAX_GRID:
        raise InvalidParameter('--grid', f'N and M must lie in [2, {MAX_GRID}], got {args.grid}')
    if args.out is not None:
        if not args.out.endswith('.png'):
            raise InvalidParameter('--out', f'must name a .png file, got {args.out}')
        check_output_file('--out', args.out)


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        names, low, high = _parse_sweep(args.sweep)
        _check(args)
        config = config_from_file(args.params_file)
    except InvalidParameter as error:
        print(f'stability_map: error: {error}', file=sys.stderr)
        return 2
    n_angles, n_values = args.grid
    values = np.linspace(low, high, n_values)
    start = time.perf_counter()
    result = design_map(config, names, values, joint_range_angles(config.dynamics, n_angles))
    elapsed = time.perf_counter() - start
    at_target = design_map(config, names, values, [config.theta_d])
    target = {
        'theta_d_rad': config.theta_d,
        'theorem_m': runs(values, at_target.theorem[:, 0]),
        'exact_m': runs(values, at_target.exact[:, 0]),
        'exact_commandable_m': runs(values, at_target.exact[:, 0] & at_target.within_max[:, 0]),
    }
    if args.out is not None:
        try:
            draw(config, result, args.out, args.params_file)
        except OSError as error:
            print(f'stability_map: error: --out: cannot write {args.out}: {error.strerror}',
                  file=sys.stderr)
            return 2
    if args.json:
        document = {'params_file': args.params_file, **result.as_dict(), 'at_theta_d': target,
                    'file_values_m': {n: getattr(config.geometry, n) for n in names},
                    'figure': args.out, 'seconds': elapsed}
        print(json.dumps(document, allow_nan=False))
        return 0
    swept = '='.join(names)
    shares = ', '.join(f'{name} {100 * share:.1f} %' for name, share in result.fractions().items())
    print(f'stability_map: {swept} over [{low:g}, {high:g}] m ({n_values} values) x theta_d over '
          f'the joint range ({n_angles} angles), {args.params_file}: {shares} ({elapsed:.2f} s)')
    print(f"  at the file's theta_d = {config.theta_d:.6f} rad, {swept} in m: thm:sc "
          f'{_ranges(target["theorem_m"])}; exact criterion {_ranges(target["exact_m"])}; '
          f'exact and within max_tension {_ranges(target["exact_commandable_m"])}'
          + (f'; figure {args.out}' if args.out else ''))
    return 0


def _ranges(intervals):
    if not intervals:
        return 'nowhere'
    return ', '.join(f'[{lo:.4g}, {hi:.4g}]' for lo, hi in intervals)


def _symbol(names):
    return ' = '.join(f'${_SYMBOLS.get(n, n[0] + "_" + n[1:])}$' for n in names)


def draw(config, result, path, source=''):
    """Write the map of ``result`` (a DesignMap of ``config``) to ``path`` as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    order = list(Region)
    figure = Figure(figsize=FIGURE_SIZE, dpi=FIGURE_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.pcolormesh(result.theta_d, result.values, result.regions,
                    cmap=ListedColormap([_COLOURS[r] for r in order]),
                    norm=BoundaryNorm(np.arange(len(order) + 1) - 0.5, len(order)),
                    shading='nearest', rasterized=True)
    present = {Region(code) for code in np.unique(result.regions)}
    handles = [Patch(facecolor=_COLOURS[r], edgecolor='0.3', linewidth=0.4,
                     label=_LABELS[r].format(max=result.max_tension))
               for r in reversed(order) if r in present]
    if Region.INVALID_GEOMETRY in present:
        # Hatch the invalid rows, so that white reads as "no rig" rather than as a region.
        invalid = (result.regions == Region.INVALID_GEOMETRY).astype(float)
        axes.contourf(result.theta_d, result.values, invalid, levels=[0.5, 1.5],
                      colors='none', hatches=['////'])
        handles[-1] = Patch(facecolor='white', edgecolor='0.3', hatch='////', linewidth=0.4,
                            label=_LABELS[Region.INVALID_GEOMETRY])
    axes.axvline(config.theta_d, color='black', linestyle='--', linewidth=0.8)
    handles.append(Line2D([], [], color='black', linestyle='--', linewidth=0.8,
                          label=rf"file's $\theta_d$ = {config.theta_d:.3f} rad"))
    file_values = {}
    for name in result.parameters:
        file_values.setdefault(getattr(config.geometry, name), []).append(name)
    low, high = result.values[0], result.values[-1]
    for style, (value, names) in zip((':', '-.', (0, (1, 3))), sorted(file_values.items())):
        if low <= value <= high:
            axes.axhline(value, color='black', linestyle=style, linewidth=0.9)
            handles.append(Line2D([], [], color='black', linestyle=style, linewidth=0.9,
                                  label=f"file's {_symbol(names)} = {value:.3f} m"))
    if len(file_values) == 1 and low <= next(iter(file_values)) <= high:
        axes.plot(config.theta_d, next(iter(file_values)), marker='*', color='white',
                  markeredgecolor='black', markersize=9, linestyle='none')
        handles.append(Line2D([], [], marker='*', color='white', markeredgecolor='black',
                              markersize=8, linestyle='none', label="the file's rig"))
    axes.set_xlabel(r'target angle $\theta_d$ [rad]', fontsize=8)
    axes.set_ylabel(f'{_symbol(result.parameters)} [m]', fontsize=8)
    axes.tick_params(labelsize=7)
    top = axes.secondary_xaxis('top', functions=(np.degrees, np.radians))
    top.set_xlabel(r'$\theta_d$ [deg]', fontsize=7)
    top.tick_params(labelsize=6.5)
    axes.legend(handles=handles, fontsize=6.5, loc='upper center', bbox_to_anchor=(0.5, -0.17),
                ncol=2, frameon=False, handlelength=1.8, columnspacing=1.0)
    name = source.rsplit('/', 1)[-1]
    axes.set_title(f'{name}: $F_1$ = {config.control.muscle1_tension:g} N, '
                   f'max {config.control.max_tension:g} N', fontsize=7)
    write_atomically(path, lambda stream: figure.savefig(stream, format='png'), binary=True)


if __name__ == '__main__':
    sys.exit(main())
