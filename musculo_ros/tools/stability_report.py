"""
``stability_report``: the stability analysis of one case, as text or JSON.

    ros2 run musculo_ros stability_report --params-file FILE [--theta-d RAD] [--json]

Reads the same ROS 2 parameter file the nodes read. Exit status 0 on a
report (whatever its verdict), 2 on bad input, with one line naming the
parameter.
"""

import json
import math
import sys

from musculo_ros.core.config import config_from_file
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.model import SEGMENTS
from musculo_ros.core.stability import analyse
from musculo_ros.tools.arguments import OneLineParser
import numpy as np

_LEMMA_OF_MUSCLE = {1: 'lem:1', 2: 'lem:2'}


def build_parser():
    parser = OneLineParser(
        prog='stability_report',
        description="Stability of theta_d for the musculo_ros rig: the paper's sufficient "
                    "condition (thm:sc), the exact criterion P''(theta_d) > 0, equilibria "
                    'and basin.')
    parser.add_argument('--params-file', required=True,
                        help='ROS 2 parameter file (as given to the nodes)')
    parser.add_argument('--theta-d', type=float, default=None, metavar='RAD',
                        help='target angle in rad (default: theta_d of the file)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        if args.theta_d is not None and not math.isfinite(args.theta_d):
            raise InvalidParameter('theta_d', f'must be finite, got {args.theta_d}')
        config = config_from_file(args.params_file, theta_d=args.theta_d)
        analysis = analyse(config)
    except InvalidParameter as error:
        print(f'stability_report: error: {error}', file=sys.stderr)
        return 2
    if args.json:
        document = analysis.as_dict()
        document['params_file'] = args.params_file
        document['joint_range'] = [config.dynamics.theta_min, config.dynamics.theta_max]
        print(json.dumps(document, allow_nan=False))
    else:
        print(format_report(config, analysis, args.params_file))
    return 0


def format_report(config, analysis, source):
    """Return the human-readable report."""
    dyn = config.dynamics
    theorem = analysis.theorem
    f1, f2 = analysis.tensions
    alphas = np.degrees(config.geometry.alphas())
    lines = [
        f'musculo_ros stability report: {source}',
        f'  target        theta_d = {analysis.theta_d:.6f} rad '
        f'({math.degrees(analysis.theta_d):.3f} deg)',
        f'  joint range   [{dyn.theta_min:.6f}, {dyn.theta_max:.6f}] rad',
        f'  tensions      F1 = {f1:.4f} N, F2 = {f2:.4f} N  '
        f'({"both positive" if analysis.tensions_positive else "NOT all positive"}'
        f'{", above control.max_tension" if max(f1, f2) > config.control.max_tension else ""})',
        '  assumptions   eq:assum1, eq:assum2 hold; alpha_11, alpha_12, alpha_21, alpha_22 = '
        + ', '.join(f'{a:.3f}' for a in alphas) + ' deg',
        '',
        f"The paper's sufficient condition (thm:sc), theta0 = {theorem.theta0:.6f} rad "
        f'(theta01 bound {theorem.theta0_bound:.6f})',
        f'  ifpcond  Theta_0  = {_interval(theorem.positive_tension_interval)}  '
        f'{_pass(theorem.positive_tension)}',
    ]
    for (i, j), interval, ok, curvature in zip(SEGMENTS, theorem.lemma_intervals,
                                               theorem.lemma_holds,
                                               theorem.curvature_at_target):
        lines.append(f'  {_LEMMA_OF_MUSCLE[i]}    Theta_{i}{j} = {_interval(interval)}  '
                     f"{_pass(ok)}   (f''(theta_d; {i},{j}) = {curvature:+.4e} m/rad^2)")
    lines.append(f'  thm:sc   Theta_0 & Theta_11 & Theta_12 & Theta_21 & Theta_22 = '
                 f'{_interval(theorem.interval)}')
    lines.append('           -> theta_d is ' + (
        'GUARANTEED asymptotically stable by the theorem' if theorem.holds
        else 'not guaranteed by the theorem'))
    if theorem.lemma_counterexamples:
        lines.append("  WARNING: the lemma promised f'' > 0 but it is not, for segments "
                     + ', '.join(theorem.lemma_counterexamples))
    lin = analysis.linearisation
    eigen = ', '.join(_complex(z) for z in lin.eigenvalues)
    lines += [
        '',
        "Exact local criterion (constant F: stable iff P''(theta_d) > 0)",
        f"  P''(theta_d) = {analysis.stiffness:+.6g} N m/rad  -> "
        f'{analysis.exact_verdict.replace("_", " ")}',
        f"  linearisation I x'' + mu x' + P'' x = 0: eigenvalues {eigen} 1/s",
        f'  damping ratio {_number(lin.damping_ratio)}, natural frequency '
        f'{_number(lin.natural_frequency)} rad/s, time constant {_number(lin.time_constant)} s',
        '  theta_d where the exact criterion holds with positive tensions: '
        + (', '.join(_interval(iv, closed=True) for iv in analysis.stable_intervals) or 'none'),
        f'  share of that set the theorem guarantees: {_percent(analysis.theorem_coverage)}',
        '',
        'Equilibria of these tensions in the joint range (eq:peq)',
    ]
    for eq in analysis.equilibria:
        lines.append(f'  theta = {eq.theta:+.6f} rad  {"stable  " if eq.stable else "unstable"}'
                     f'  {eq.kind.replace("_", " ")}  (P\'\' = {eq.stiffness:+.4g} N m/rad)')
    if not analysis.equilibria:
        lines.append('  none')
    if analysis.basin is None:
        lines.append('Basin of theta_d: none (theta_d is not a stable equilibrium)')
    else:
        margin = ('unbounded (joint limits on both sides)' if math.isinf(analysis.energy_margin)
                  else f'{analysis.energy_margin:.4g} J')
        lines.append(f'Basin of theta_d (at rest): {_interval(analysis.basin, closed=True)}; '
                     f'energy margin {margin}')
    return '\n'.join(lines)


def _interval(interval, closed=False):
    if interval is None:
        return 'empty'
    left, right = ('[', ']') if closed else ('(', ')')
    return f'{left}{interval[0]:+.6f}, {interval[1]:+.6f}{right} rad'


def _pass(ok):
    return 'pass' if ok else 'FAIL'


def _number(value):
    return '-' if not math.isfinite(value) else f'{value:.4g}'


def _percent(value):
    return '-' if not math.isfinite(value) else f'{100.0 * value:.1f} %'


def _complex(z):
    return f'{z.real:.4g}' if z.imag == 0.0 else f'{z.real:.4g}{z.imag:+.4g}j'


if __name__ == '__main__':
    sys.exit(main())
