"""
``rig_description``: the URDF of the rig, written from the geometry parameters.

    ros2 run musculo_ros rig_description [--params-file FILE] [--joint-name joint1] [-o rig.urdf]

Prints the URDF of :func:`musculo_ros.core.rig_description.rig_urdf` for
the case of ``FILE`` (a ROS 2 parameter file, read as the nodes read it;
default: the experiment's stable arrangement), or writes it to ``-o``.
``view.launch.py`` gives its output to robot_state_publisher as
``robot_description``, as a ROS package gives xacro's. Exit status 2 with
one line naming the option or the parameter for refused input.
"""

import sys

from musculo_ros.core.config import config_from_parameters, load_parameter_file
from musculo_ros.core.errors import InvalidParameter
from musculo_ros.core.rig_description import JOINT_NAME, rig_urdf
from musculo_ros.tools.arguments import OneLineParser
from musculo_ros.tools.output_files import check_output_file, write_atomically


def build_parser() -> OneLineParser:
    parser = OneLineParser(prog='rig_description', description=__doc__.split('\n')[1])
    parser.add_argument('--params-file', default=None,
                        help='ROS 2 parameter file of the case (default: the stable rig)')
    parser.add_argument('--joint-name', default=JOINT_NAME,
                        help=f'name of the joint, as in /joint_states (default {JOINT_NAME})')
    parser.add_argument('-o', '--output', default=None,
                        help='write the URDF to this file (default: standard output)')
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        values = {} if args.params_file is None else load_parameter_file(args.params_file)
        urdf = rig_urdf(config_from_parameters(values), joint_name=args.joint_name)
        if args.output is not None:
            check_output_file('--output', args.output)
    except InvalidParameter as error:
        print(f'rig_description: error: {error}', file=sys.stderr)
        return 2
    if args.output is None:
        sys.stdout.write(urdf)
    else:
        write_atomically(args.output, lambda stream: stream.write(urdf))
    return 0


if __name__ == '__main__':
    sys.exit(main())
