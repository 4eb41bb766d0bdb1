"""
The live view as a picture: rig_view's scene drawn from its own points, into a PNG.

    python -m musculo_ros.tools.view_snapshot [--params-file FILE] --theta RAD
        [--theta-d RAD] [--tensions F1 F2] [--state converging] [--stale] -o view.png

Draws the :class:`musculo_ros.core.rig_scene.RigScene` that ``rig_view``
sends (the very points of its ``/rig_markers`` and of its Foxglove
``SceneUpdate``) with matplotlib, as RViz or Foxglove would show it seen
from +z; the picture says so in its corner: it is no screenshot of either
app. Exit status 2 with one line for refused input.
"""

import math
import sys

import matplotlib
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from musculo_ros.core.config import config_from_parameters, load_parameter_file
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.rig_layout import drawn_link_length
from musculo_ros.core.rig_scene import rig_scene, RigScene, Shape
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.output_files import check_output_file, write_atomically
import numpy as np

DPI = 200
SIZE_IN = (4.0, 4.0)
# Points of line width per metre of the scene's line widths (the scene gives
# widths in m; a 6 mm muscle is drawn 3.6 pt wide at this picture's scale).
_POINTS_PER_METRE = 600.0
LABEL = "drawn from rig_view's scene primitives (the points of /rig_markers), not a screenshot"


def _rgba(colour):
    return (colour.r, colour.g, colour.b, colour.a)


def snapshot(path: str, scene: RigScene) -> str:
    """Write ``scene`` seen from +z (x right, y up, mm) to the PNG ``path``; return ``path``."""
    with matplotlib.rc_context({'font.size': 7}):
        figure = Figure(figsize=SIZE_IN, dpi=DPI, layout='constrained')
        FigureCanvasAgg(figure)
        axes = figure.add_subplot()
        for primitive in scene.primitives:
            if not primitive.visible:
                continue
            points = 1e3 * primitive.points[:, :2]
            colour = _rgba(primitive.colours[0])
            width = _POINTS_PER_METRE * primitive.size
            if primitive.shape is Shape.LINE_STRIP:
                axes.plot(points[:, 0], points[:, 1], color=colour, lw=width,
                          solid_capstyle='round')
            elif primitive.shape is Shape.LINE_LIST:
                for start, end in zip(points[0::2], points[1::2]):
                    axes.plot([start[0], end[0]], [start[1], end[1]], color=colour, lw=width,
                              solid_capstyle='round')
            elif primitive.shape is Shape.SPHERES:
                colours = [_rgba(c) for c in primitive.colours] * (
                    len(points) if len(primitive.colours) == 1 else 1)
                axes.scatter(points[:, 0], points[:, 1], s=(0.5 * width) ** 2, c=colours,
                             zorder=5)
            else:
                axes.text(points[0, 0], points[0, 1], primitive.text, color=colour,
                          family='monospace', va='top', ha='left', fontsize=6)
                axes.update_datalim(points[:1])
        axes.set_aspect('equal', adjustable='datalim')
        axes.margins(0.08)
        axes.set_xlabel('x [mm] (rig_base)')
        axes.set_ylabel('y [mm]')
        axes.set_title(LABEL, fontsize=5)
        axes.autoscale_view()
        write_atomically(path, lambda stream: figure.savefig(stream, dpi=DPI, format='png'),
                         binary=True)
    return path


def build_parser() -> OneLineParser:
    parser = OneLineParser(prog='view_snapshot', description=__doc__.split('\n')[1])
    parser.add_argument('--params-file', default=None,
                        help='ROS 2 parameter file of the case (default: the stable rig)')
    parser.add_argument('--theta', type=float, required=True, help='joint angle [rad]')
    parser.add_argument('--theta-d', type=float, default=None, help='target [rad] (the ghost)')
    parser.add_argument('--tensions', type=float, nargs=2, default=None, metavar=('F1', 'F2'),
                        help="tensions [N] (the muscles' widths)")
    parser.add_argument('--state', default=None, help="the monitor's state for the text")
    parser.add_argument('--stale', action='store_true', help='draw the stale view')
    parser.add_argument('-o', '--output', required=True, help='the PNG to write')
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        for option, value in (('--theta', args.theta), ('--theta-d', args.theta_d)):
            if value is not None and not math.isfinite(value):
                raise InvalidParameter(option, f'must be a finite angle in rad, got {value}')
        if args.tensions is not None and not np.all(np.isfinite(args.tensions)):
            raise InvalidParameter('--tensions', f'must be finite, got {args.tensions}')
        if not args.output.endswith('.png'):
            raise InvalidParameter('--output', f'must name a .png file, got {args.output!r}')
        check_output_file('--output', args.output)
        values = {} if args.params_file is None else load_parameter_file(args.params_file)
        config = config_from_parameters(values)
    except InvalidParameter as error:
        print(f'view_snapshot: error: {error}', file=sys.stderr)
        return 2
    stale_for = 1.0 if args.stale else None
    scene = rig_scene(config.geometry, drawn_link_length(config.geometry),
                      config.control.max_tension, args.theta, args.theta_d, args.tensions,
                      args.state, stale_for)
    print(snapshot(args.output, scene))
    return 0


if __name__ == '__main__':
    sys.exit(main())
