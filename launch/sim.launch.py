"""
Launch the simulated rig in closed loop: sim_rig, commander, stability_monitor.

    ros2 launch musculo_ros sim.launch.py params_file:=<file> theta_d:=0.2618 use_sim_time:=true
    ros2 launch musculo_ros sim.launch.py record:=true bag:=run1

``params_file`` defaults to the experiment's stable arrangement; its
``theta_d`` holds unless ``theta_d:=`` is given. With
``use_sim_time`` sim_rig publishes ``/clock`` and the other nodes follow it.
With ``record`` the ``recorder`` writes the run into the rosbag2 bag ``bag``
(default: ``rosbag2_<date>-<time>`` in the working directory; it must not
exist), for ``analyze_bag``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from musculo_ros.core.config import command_line_theta_d


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory('musculo_ros'), 'config',
                                  'paper_rig_stable.yaml')
    params_file = LaunchConfiguration('params_file')
    theta_d = LaunchConfiguration('theta_d')
    use_sim_time = LaunchConfiguration('use_sim_time')
    sim_time = ParameterValue(use_sim_time, value_type=bool)

    def commander(context):
        # Run once the arguments are known: only a theta_d given goes in.
        return [Node(package='musculo_ros', executable='commander', name='commander',
                     output='screen',
                     parameters=[params_file, {'use_sim_time': sim_time},
                                 *command_line_theta_d(theta_d.perform(context))])]

    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter file of the case'),
        DeclareLaunchArgument('theta_d', default_value='',
                              description='target joint angle theta_d [rad], over the '
                                          "parameter file's (empty: the file's)"),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='run on /clock published by sim_rig'),
        DeclareLaunchArgument('record', default_value='false',
                              description='record the run with the recorder'),
        DeclareLaunchArgument('bag', default_value='',
                              description='directory of the bag (empty: rosbag2_<date>-<time>)'),
        Node(package='musculo_ros', executable='recorder', name='recorder', output='screen',
             condition=IfCondition(LaunchConfiguration('record')),
             # A string whatever it reads like: '' (the default name), 1, 2026_12_13.
             parameters=[{'output': ParameterValue(LaunchConfiguration('bag'), value_type=str),
                          'use_sim_time': sim_time}]),
        Node(package='musculo_ros', executable='sim_rig', name='sim_rig', output='screen',
             parameters=[params_file, {'publish_clock': sim_time}]),
        OpaqueFunction(function=commander),
        Node(package='musculo_ros', executable='stability_monitor', name='stability_monitor',
             output='screen', parameters=[params_file, {'use_sim_time': sim_time}]),
    ])
