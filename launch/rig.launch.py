"""
Launch the real rig: encoder_driver, commander and stability_monitor.

    ros2 launch musculo_ros rig.launch.py [params_file:=<rig file>]
        [encoder_params:=<encoder file>] [theta_d:=0.2618] [record:=true [bag:=run1]]

``params_file`` is the rig's geometry and dynamics (default: the
experiment's stable arrangement), whose ``theta_d`` holds unless
``theta_d:=`` is given; ``encoder_params`` the bus and encoder
(default: ``config/encoder_cia406.yaml``; ``config/encoder_dbc.yaml`` for
an encoder behind a microcontroller). The tensions are weights: the
commander logs and publishes the mass to hang on each line, and the
monitor times the run from the release of the held link. With ``record``
the ``recorder`` writes every run into the rosbag2 bag ``bag`` (default
``rosbag2_<date>-<time>``), for ``analyze_bag``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.parameter_descriptions import ParameterValue
from musculo_ros.core.config import command_line_theta_d


def generate_launch_description():
    config = os.path.join(get_package_share_directory('musculo_ros'), 'config')
    params_file = LaunchConfiguration('params_file')
    encoder_params = LaunchConfiguration('encoder_params')
    theta_d = LaunchConfiguration('theta_d')
    dbc_file = LaunchConfiguration('dbc_file')

    def commander(context):
        # Run once the arguments are known: only a theta_d given goes in.
        return [Node(package='musculo_ros', executable='commander', name='commander',
                     output='screen',
                     parameters=[params_file, {'control.actuation': 'weights'},
                                 *command_line_theta_d(theta_d.perform(context))])]

    return LaunchDescription([
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(config, 'paper_rig_stable.yaml'),
                              description='ROS 2 parameter file of the rig'),
        DeclareLaunchArgument('encoder_params',
                              default_value=os.path.join(config, 'encoder_cia406.yaml'),
                              description='parameter file of the CAN bus and the encoder'),
        DeclareLaunchArgument('theta_d', default_value='',
                              description='target joint angle theta_d [rad], over the '
                                          "parameter file's (empty: the file's)"),
        DeclareLaunchArgument('dbc_file',
                              default_value=os.path.join(config, 'joint_encoder.dbc'),
                              description='DBC file of the dbc protocol'),
        DeclareLaunchArgument('record', default_value='false',
                              description='record the runs with the recorder'),
        DeclareLaunchArgument('bag', default_value='',
                              description='directory of the bag (empty: rosbag2_<date>-<time>)'),
        Node(package='musculo_ros', executable='recorder', name='recorder', output='screen',
             condition=IfCondition(LaunchConfiguration('record')),
             # A string whatever it reads like: '' (the default name), 1, 2026_12_13.
             parameters=[{'output': ParameterValue(LaunchConfiguration('bag'),
                                                   value_type=str)}]),
        # A managed node: with autostart it configures and activates itself.
        LifecycleNode(package='musculo_ros', executable='encoder_driver', name='encoder_driver',
                      namespace='', output='screen',
                      parameters=[params_file, encoder_params, {'encoder.dbc_file': dbc_file}]),
        OpaqueFunction(function=commander),
        Node(package='musculo_ros', executable='stability_monitor', name='stability_monitor',
             output='screen', parameters=[params_file]),
    ])
