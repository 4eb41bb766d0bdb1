"""
``design_sweep``: which pulley placements guarantee the widest theta_d range, and converge.

    ros2 run musculo_ros design_sweep --out DIR [--params-file FILE]
        [--range FIELD LO HI]... [--designs N] [--sampling sobol|lhs|grid] [--seed S]
        [--theta-d RAD] [--robustness M] [--basin N] [--chunk K] [--resume]
        [--scheduler tcp://host:8786 | --workers W]
        [--best K] [--min-probability P] [--write-params DIR] [--figures DIR]

Samples N designs of the geometry fields given by ``--range`` (default
d1, d2, b1, b2 over :data:`musculo_ros.core.design_space.DEFAULT_RANGES`)
on top of the case of ``--params-file`` (default: the rig's own values)
and evaluates each with :mod:`musculo_ros.core.design_space`, in chunks
of designs, each chunk one Dask task (:mod:`musculo_ros.tools.sweep_dask`):
on an embedded ``LocalCluster`` (one worker process a core,
``--workers``) or on the cluster of ``--scheduler``. Each finished chunk
becomes one Parquet file of the dataset ``--out``
(:mod:`musculo_ros.tools.sweep_dataset`: ``part-NNNNN.parquet``, beside
the run's inputs in ``_sweep.json``); ``--resume`` skips the chunks
already written. At the
end it prints the best K designs by the criterion of
:func:`musculo_ros.core.design_space.scores`, writes their parameter
files (``--write-params``) and the figures (``--figures``: the criterion
over two design axes, and the Pareto front of guaranteed range against
P(converge)). Ctrl-C cancels the tasks and closes the cluster; a later
``--resume`` goes on. Exit status 0, 2 with one line on bad input, 130
on SIGINT (143 on SIGTERM).
"""

import importlib.util
import json
import math
import os
import signal
import sys
import threading
import time

from musculo_ros.core.config import config_from_file, config_from_parameters
from musculo_ros.core.design_map import GEOMETRY_FIELDS
from musculo_ros.core.design_space import (best_designs, check_some_valid, DEFAULT_RANGES,
                                           DesignSpace, parameters_of, pareto_front,
                                           Robustness, sample_designs, Sampling, scores,
                                           SweepSpec)
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.output_files import check_output_directory, write_atomically
from musculo_ros.tools.progress import progress_bar
from musculo_ros.tools.sweep_dask import default_chunk, run_on_dask, start_cluster
from musculo_ros.tools.sweep_dataset import (check_dataset, chunk_bounds, open_dataset,
                                             pending_chunks, read_dataset)
import numpy as np
import yaml

# The plain progress line when standard error is no terminal.
PLAIN_PROGRESS_SECONDS = 10.0
FIGURE_DPI = 200


class Stopped(Exception):
    """SIGINT or SIGTERM arrived during the sweep."""

    def __init__(self, number):
        super().__init__(number)
        self.number = number


def build_parser():
    parser = OneLineParser(
        prog='design_sweep',
        description='Sweep a design space of pulley placements: the theta_d ranges thm:sc '
                    'guarantees, the tensions and grams at theta_d and, with --robustness, '
                    'the probability that perturbed rigs converge; on Dask.')
    parser.add_argument('--params-file', default=None,
                        help="the fixed part of every design (default: the rig's own values, "
                             'config/paper_rig_stable.yaml)')
    parser.add_argument('--range', nargs=3, action='append', metavar=('FIELD', 'LO', 'HI'),
                        help='a geometry field of the design and its range in m (repeat it; '
                             'default: ' + ', '.join(f'{n} {lo:g} {hi:g}' for n, (lo, hi)
                                                     in DEFAULT_RANGES.items()) + ')')
    parser.add_argument('--designs', type=int, default=512,
                        help='N designs (with --sampling grid: N points per axis; '
                             'default 512)')
    parser.add_argument('--sampling', default=Sampling.SOBOL.value,
                        choices=[s.value for s in Sampling], help='default sobol')
    parser.add_argument('--seed', default='0', help='seed of the sample and the rigs '
                                                    '(an integer >= 0; default 0)')
    parser.add_argument('--theta-d', type=float, default=None,
                        help="the target (rad) for tensions and robustness (default the file's)")
    parser.add_argument('--angles', type=int, default=400,
                        help='theta_d angles over the joint range for the ranges (default 400)')
    parser.add_argument('--robustness', type=int, default=None, metavar='M',
                        help='simulate M perturbed rigs a design from theta(0)')
    parser.add_argument('--mass-tolerance', type=float, default=1e-3,
                        help='each weight off by up to this, kg (default 0.001)')
    parser.add_argument('--length-tolerance', type=float, default=5e-4,
                        help='each geometry field off by up to this, m (default 0.0005)')
    parser.add_argument('--relative-tolerance', type=float, default=0.2,
                        help='I and mu off by up to this fraction (default 0.2)')
    parser.add_argument('--t-end', type=float, default=10.0,
                        help='simulated time of a perturbed rig, s (default 10)')
    parser.add_argument('--basin', type=int, default=None, metavar='N',
                        help="basin_map's N x N basin fraction for each design")
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='the Parquet dataset (a directory)')
    parser.add_argument('--resume', action='store_true',
                        help='go on with the sweep in --out, skipping its finished chunks')
    parser.add_argument('--chunk', type=int, default=None,
                        help='designs per task (default: sized for seconds a task)')
    parser.add_argument('--scheduler', default=None, metavar='ADDRESS',
                        help='a running Dask scheduler, e.g. tcp://host:8786 '
                             '(default: an embedded LocalCluster)')
    parser.add_argument('--workers', type=int, default=None,
                        help='worker processes of the embedded cluster (default one a core)')
    parser.add_argument('--best', type=int, default=10, metavar='K',
                        help='designs in the final table (default 10)')
    parser.add_argument('--min-probability', type=float, default=0.99,
                        help='P(converge) a design needs to rank (default 0.99)')
    parser.add_argument('--write-params', default=None, metavar='DIR',
                        help='write a parameter file for each of the best K designs')
    parser.add_argument('--figures', default=None, metavar='DIR',
                        help='write criterion.png and pareto.png')
    parser.add_argument('--axes', nargs=2, default=None, metavar=('X', 'Y'),
                        help='the design fields of the criterion figure (default the first two)')
    return parser


def _ranges(args):
    if args.range is None:
        return dict(DEFAULT_RANGES)
    ranges = {}
    for name, low, high in args.range:
        if name in ranges:
            raise InvalidParameter('--range', f'gives {name} twice')
        if name not in GEOMETRY_FIELDS:
            raise InvalidParameter('--range', f'unknown geometry field {name!r}; one of '
                                              f'{", ".join(GEOMETRY_FIELDS)}')
        try:
            ranges[name] = (float(low), float(high))
        except ValueError:
            raise InvalidParameter('--range', f'{name}: LO and HI must be numbers in m, got '
                                              f'{low!r}, {high!r}') from None
    return ranges


def _seed(text):
    try:
        seed = int(text)
    except ValueError:
        raise InvalidParameter('--seed', f'must be an integer >= 0, got {text!r}') from None
    if not 0 <= seed < 2 ** 63:
        raise InvalidParameter('--seed', f'must be an integer in [0, 2^63), got {seed}')
    return seed


def _option(error):
    """Return the command-line option of a core InvalidParameter's parameter."""
    return '--' + error.parameter.replace('_', '-')


def prepare(args):
    """Check everything and build (spec, designs, run inputs) before any worker starts."""
    try:
        space = DesignSpace.from_ranges(_ranges(args))
    except InvalidParameter as error:
        raise InvalidParameter('--range', error.reason) from None
    seed = _seed(args.seed)
    config = (config_from_parameters({}) if args.params_file is None
              else config_from_file(args.params_file))
    theta_d = config.theta_d if args.theta_d is None else args.theta_d
    robustness = None
    if args.robustness is not None:
        try:
            robustness = Robustness(args.robustness, seed, args.mass_tolerance,
                                    args.length_tolerance, args.relative_tolerance, args.t_end)
        except InvalidParameter as error:
            raise InvalidParameter(_option(error), error.reason) from None
    try:
        spec = SweepSpec(config, space, theta_d, args.angles, robustness, args.basin)
        designs = sample_designs(space, args.designs, Sampling(args.sampling), seed)
    except InvalidParameter as error:
        raise InvalidParameter(_option(error), error.reason) from None
    try:
        check_some_valid(config, space, designs)
    except InvalidParameter as error:
        raise InvalidParameter('--range', error.reason) from None
    for option, value, low in (('--best', args.best, 1), ('--chunk', args.chunk, 1),
                               ('--workers', args.workers, 1)):
        if value is not None and value < low:
            raise InvalidParameter(option, f'must be at least {low}, got {value}')
    if not 0.0 <= args.min_probability <= 1.0:
        raise InvalidParameter('--min-probability', f'must lie in [0, 1], got '
                                                    f'{args.min_probability}')
    if args.axes is not None:
        for name in args.axes:
            if name not in space.names:
                raise InvalidParameter('--axes', f'{name} is no field of the design '
                                                 f'({", ".join(space.names)})')
    check_output_directory('--out', args.out)
    for option in ('write_params', 'figures'):
        if getattr(args, option) is not None:
            check_output_directory('--' + option.replace('_', '-'), getattr(args, option))
    inputs = {
        'parameters': config.as_parameters(), 'ranges': {n: [lo, hi] for n, lo, hi in
                                                         zip(space.names, space.low, space.high)},
        'designs': args.designs, 'sampling': args.sampling, 'seed': seed, 'theta_d': theta_d,
        'angles': args.angles, 'robustness': None if robustness is None else {
            'rigs': robustness.rigs, 'mass_tolerance_kg': robustness.mass_tolerance,
            'length_tolerance_m': robustness.length_tolerance,
            'relative_tolerance': robustness.relative_tolerance, 't_end_s': robustness.t_end,
            'distribution': 'independent uniform on [-tolerance, +tolerance]'},
        'basin': args.basin,
    }
    return spec, designs, json.loads(json.dumps(inputs))


class Progress:
    """A bar on a terminal; elsewhere a plain line every PLAIN_PROGRESS_SECONDS, from a thread."""

    def __init__(self, total, done, stream=sys.stderr):
        self.total, self.done, self.stream = total, done, stream
        self.began = time.monotonic()
        self.bar = progress_bar(total=total, unit='design', description='design_sweep')
        self.bar.update(done)
        self.stopped = threading.Event()
        self.ticker = None
        if self.bar.disable:
            # A line on a timer, not on each chunk: a chunk may take longer than that.
            self.ticker = threading.Thread(target=self._tick, name='design_sweep-progress',
                                           daemon=True)
            self.ticker.start()

    def __call__(self, _chunk, designs):
        self.done += designs
        self.bar.update(designs)

    def _tick(self):
        while not self.stopped.wait(PLAIN_PROGRESS_SECONDS):
            self._line()

    def _line(self):
        print(f'design_sweep: {self.done}/{self.total} designs, '
              f'{time.monotonic() - self.began:.0f} s', file=self.stream, flush=True)

    def close(self):
        self.bar.close()
        if self.ticker is not None:
            self.stopped.set()
            self.ticker.join()
            self._line()


def _stop_on_signals():
    def stop(number, _frame):
        raise Stopped(number)
    previous = {number: signal.signal(number, stop) for number in (signal.SIGINT,
                                                                   signal.SIGTERM)}
    return previous


def main(argv=None):
    args = build_parser().parse_args(argv)
    try:
        spec, designs, inputs = prepare(args)
        stored_chunk = check_dataset(args, inputs)
    except InvalidParameter as error:
        print(f'design_sweep: error: {error}', file=sys.stderr)
        return 2
    if stored_chunk is not None and not pending_chunks(args.out, len(designs), stored_chunk):
        # A finished sweep resumed: nothing to run, so no cluster; the report again.
        return report(args, spec, designs, read_dataset(args.out))
    previous = _stop_on_signals()
    client = cluster = None
    try:
        try:
            client, cluster = start_cluster(args.scheduler, args.workers)
            workers = len(client.scheduler_info()['workers']) or 1
            chunk = stored_chunk or args.chunk or default_chunk(spec, designs, workers)
            chunk, pending = open_dataset(args, inputs, len(designs), chunk)
        except InvalidParameter as error:
            print(f'design_sweep: error: {error}', file=sys.stderr)
            return 2
        except OSError as error:
            print(f'design_sweep: error: --scheduler: cannot reach {args.scheduler}: {error}'
                  if args.scheduler else f'design_sweep: error: {error}', file=sys.stderr)
            return 2
        dashboard = client.dashboard_link if importlib.util.find_spec('bokeh') else \
            'none (pip install bokeh for one)'
        remaining = sum(b - a for k, (a, b) in enumerate(chunk_bounds(len(designs), chunk))
                        if k in set(pending))
        print(f'design_sweep: {len(designs)} designs of {", ".join(spec.space.names)} in '
              f'chunks of {chunk}, {remaining} to run on {workers} worker(s) at '
              f'{client.scheduler.address}; dashboard {dashboard}', file=sys.stderr, flush=True)
        progress = Progress(len(designs), len(designs) - remaining)
        try:
            run_on_dask(client, spec, designs, args.out, chunk, pending, progress)
        finally:
            progress.close()
    except Stopped as stop:
        print(f'design_sweep: stopped by signal {stop.number}: the finished chunks are in '
              f'{args.out}; --resume goes on', file=sys.stderr)
        return 128 + stop.number
    finally:
        for number in previous:
            # A second Ctrl-C while the cluster closes is ignored: it must close.
            signal.signal(number, signal.SIG_IGN)
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
        for number, handler in previous.items():
            signal.signal(number, handler)
    return report(args, spec, designs, read_dataset(args.out))


# --- the end -------------------------------------------------------------------------

def report(args, spec, designs, table):
    """Print the best designs; write their parameter files and the figures."""
    columns = {name: np.asarray(table.column(name).to_pylist(), dtype=object)
               for name in table.column_names}
    best = best_designs(columns, args.min_probability, args.best)
    score = scores(columns, args.min_probability)
    robust = spec.robustness is not None
    print(f'design_sweep: {len(table)} designs in {args.out}; criterion: the widest theta_d '
          f'interval thm:sc guarantees with feasible tensions, among the designs where '
          f'theta_d = {spec.theta_d:.6g} rad is guaranteed'
          + (f' and P(converge) >= {args.min_probability:g}' if robust else '')
          + f' (ties: {"P(converge), " if robust else ""}the stable feasible measure, '
          "P''(theta_d)): "
          f'{int(np.count_nonzero(np.isfinite(score)))} qualify')
    header = ['design', *spec.space.names, 'width_rad', 'low_rad', 'high_rad', 'stable_rad',
              "P''_Nm/rad", 'F1_N', 'F2_N', 'm1_g', 'm2_g', *(['P_converge'] if robust else [])]
    print('  ' + ' '.join(f'{h:>10}' for h in header))
    written = []
    for position in best.tolist():
        row = {name: columns[name][position] for name in columns}
        cells = [f'{row["design"]:>10d}', *(f'{row[n]:10.4f}' for n in spec.space.names),
                 *(f'{row[n]:10.4f}' for n in ('guaranteed_width_rad', 'guaranteed_low_rad',
                                               'guaranteed_high_rad',
                                               'stable_feasible_width_rad',
                                               'stiffness_nm_per_rad', 'tension1_n',
                                               'tension2_n')),
                 *(f'{row[n]:10.1f}' for n in ('mass1_g', 'mass2_g')),
                 *([f'{row["p_converge"]:10.3f}'] if robust else [])]
        print('  ' + ' '.join(cells))
        if args.write_params is not None:
            written.append(write_parameter_file(args.write_params, spec, row))
    if written:
        print(f'design_sweep: parameter files {", ".join(written)}')
    if args.figures is not None:
        for path in draw(args, spec, columns, score):
            print(f'design_sweep: figure {path}')
    return 0


def write_parameter_file(directory, spec, row):
    """Write the ROS 2 parameter file of one design; return its path."""
    values = parameters_of(spec.config, spec.space, [row[n] for n in spec.space.names],
                           spec.theta_d)
    tree = {}
    for name, value in values.items():
        node = tree
        *groups, leaf = name.split('.')
        for group in groups:
            node = node.setdefault(group, {})
        node[leaf] = value
    header = (f'# design {row["design"]} of design_sweep: widest guaranteed theta_d interval '
              f'[{row["guaranteed_low_rad"]:.6g}, {row["guaranteed_high_rad"]:.6g}] rad'
              + ('' if math.isnan(row['p_converge'])
                 else f', P(converge) = {row["p_converge"]:.4g}') + '\n')
    text = header + yaml.safe_dump({'/**': {'ros__parameters': tree}}, sort_keys=False)
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, f'design_{row["design"]:05d}.yaml')
    write_atomically(path, lambda stream: stream.write(text))
    return path


def draw(args, spec, columns, score):
    """Write the criterion over two design axes and the Pareto front; return the paths."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    os.makedirs(args.figures, exist_ok=True)
    x_name, y_name = args.axes or (spec.space.names + spec.space.names)[:2]
    paths = []
    figure = Figure(figsize=(4.2, 3.6), dpi=FIGURE_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    x = np.asarray(columns[x_name], dtype=float)
    y = np.asarray(columns[y_name], dtype=float)
    counts = np.isfinite(score)
    axes.scatter(x[~counts], y[~counts], s=6, color='0.8', label='does not qualify')
    points = axes.scatter(x[counts], y[counts], c=score[counts], s=10, cmap='viridis')
    figure.colorbar(points, ax=axes, label='widest guaranteed range [rad]')
    axes.set_xlabel(f'{x_name} [m]')
    axes.set_ylabel(f'{y_name} [m]')
    axes.set_title(f'criterion at theta_d = {spec.theta_d:.3f} rad', fontsize=8)
    axes.legend(fontsize=7, loc='upper right')
    paths.append(_save(figure, os.path.join(args.figures, 'criterion.png')))
    probability = np.asarray(columns['p_converge'], dtype=float)
    width = np.asarray(columns['guaranteed_width_rad'], dtype=float)
    if spec.robustness is None:
        return paths
    figure = Figure(figsize=(4.2, 3.4), dpi=FIGURE_DPI, layout='constrained')
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    axes.scatter(width, probability, s=6, color='0.6', label='designs')
    front = pareto_front(width, probability)
    axes.plot(width[front], probability[front], marker='o', markersize=3, color='#b2182b',
              label='Pareto front')
    axes.set_xlabel('widest guaranteed theta_d range [rad]')
    axes.set_ylabel(f'P(converge), {spec.robustness.rigs} perturbed rigs')
    axes.legend(fontsize=7, loc='lower left')
    paths.append(_save(figure, os.path.join(args.figures, 'pareto.png')))
    return paths


def _save(figure, path):
    write_atomically(path, lambda stream: figure.savefig(stream, format='png'), binary=True)
    return path


if __name__ == '__main__':
    sys.exit(main())
