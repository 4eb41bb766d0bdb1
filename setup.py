"""Build script of the musculo_ros ament_python package."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'musculo_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*.yaml') + glob('config/*.dbc')),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/rviz', glob('rviz/*.rviz')),
        ('share/' + package_name + '/foxglove', glob('foxglove/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='musculo_ros developers',
    maintainer_email='dev@musculo-ros.org',
    description='Model, stability analysis, simulator and nodes for a one-link, '
                'two-muscle musculoskeletal rig with routing points.',
    license='BSD-3-Clause',
    entry_points={
        'console_scripts': [
            'analyze_bag = musculo_ros.nodes.entry_points:analyze_bag',
            'basin_map = musculo_ros.nodes.entry_points:basin_map',
            'closed_loop_demo = musculo_ros.nodes.entry_points:closed_loop_demo',
            'commander = musculo_ros.nodes.entry_points:commander',
            'design_sweep = musculo_ros.nodes.entry_points:design_sweep',
            'encoder_driver = musculo_ros.nodes.entry_points:encoder_driver',
            'recorder = musculo_ros.nodes.entry_points:recorder',
            'rig_description = musculo_ros.nodes.entry_points:rig_description',
            'rig_view = musculo_ros.nodes.entry_points:rig_view',
            'sim_rig = musculo_ros.nodes.entry_points:sim_rig',
            'stability_monitor = musculo_ros.nodes.entry_points:stability_monitor',
            'stability_map = musculo_ros.nodes.entry_points:stability_map',
            'stability_report = musculo_ros.nodes.entry_points:stability_report',
        ],
    },
)
