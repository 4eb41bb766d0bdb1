"""
The console scripts that ``ros2 run musculo_ros <exe>`` starts.

Each installs the stop handlers of :mod:`musculo_ros.nodes.shutdown`
first and only then imports its node (rclpy, numpy and scipy take a few
hundred milliseconds to load), so that a signal at any moment after the
interpreter starts is a clean stop. The node modules keep their own
``main(args=None)``.
"""

import importlib

from musculo_ros.nodes import shutdown


def _run(module, argv=None):
    shutdown.install()
    return importlib.import_module(module).main(argv)


def commander():
    """``ros2 run musculo_ros commander``."""
    return _run('musculo_ros.nodes.commander')


def sim_rig():
    """``ros2 run musculo_ros sim_rig``."""
    return _run('musculo_ros.nodes.sim_rig')


def stability_monitor():
    """``ros2 run musculo_ros stability_monitor``."""
    return _run('musculo_ros.nodes.stability_monitor')
