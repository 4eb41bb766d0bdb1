"""
Launch the live view: robot_state_publisher with the rig's URDF, rig_view, and RViz.

    ros2 launch musculo_ros view.launch.py [params_file:=<file>] [rviz:=true] [plot:=false]
    ros2 launch musculo_ros view.launch.py foxglove:=true     # and open Foxglove on :8765

Start it beside ``sim.launch.py`` or ``rig.launch.py``, with the same
``params_file``. robot_state_publisher takes the URDF that
``rig_description`` writes from that file (as a ROS package gives it
xacro's output) and publishes ``/robot_description`` (transient local)
and the TF of the rigid parts from ``/joint_states``, mimic joints
included; ``rig_view`` draws the muscles on ``/rig_markers`` and leaves
``/robot_description`` to it. RViz opens ``rviz/rig.rviz``; RViz has no
time plot, so ``plot:=true`` adds rqt_plot of theta and theta_d. With
``foxglove`` rig_view also serves the scene on ws://127.0.0.1:8765.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import Command, LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackagePrefix


def generate_launch_description():
    share = get_package_share_directory('musculo_ros')
    default_params = os.path.join(share, 'config', 'paper_rig_stable.yaml')
    params_file = LaunchConfiguration('params_file')
    rig_description = PathJoinSubstitution([FindPackagePrefix('musculo_ros'), 'lib',
                                            'musculo_ros', 'rig_description'])
    urdf = ParameterValue(Command([rig_description, ' --params-file ', params_file]),
                          value_type=str)
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameter file of the case (the geometry '
                                          'of the URDF and of the markers)'),
        DeclareLaunchArgument('rviz', default_value='true', description='start RViz'),
        DeclareLaunchArgument('plot', default_value='false',
                              description='start rqt_plot of theta and theta_d'),
        DeclareLaunchArgument('foxglove', default_value='false',
                              description='rig_view also serves a Foxglove WebSocket view'),
        Node(package='robot_state_publisher', executable='robot_state_publisher',
             name='robot_state_publisher', output='screen',
             parameters=[{'robot_description': urdf}]),
        Node(package='musculo_ros', executable='rig_view', name='rig_view', output='screen',
             parameters=[params_file, {'publish_description': False,
                                       'foxglove': ParameterValue(
                                           LaunchConfiguration('foxglove'), value_type=bool)}]),
        Node(package='rviz2', executable='rviz2', name='rviz2', output='screen',
             arguments=['-d', os.path.join(share, 'rviz', 'rig.rviz')],
             condition=IfCondition(LaunchConfiguration('rviz'))),
        Node(package='rqt_plot', executable='rqt_plot', name='rqt_plot', output='screen',
             arguments=['/joint_states/position[0]', '/theta_d/data'],
             condition=IfCondition(LaunchConfiguration('plot'))),
    ])
