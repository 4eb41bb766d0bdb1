"""
The console scripts that ``ros2 run musculo_ros <exe>`` starts.

Each installs the stop handlers of :mod:`musculo_ros.nodes.shutdown`
first and only then imports its node or tool (rclpy, numpy and scipy are
slow to load), so that a signal at any moment after
the interpreter starts is a clean stop: exit status 0 for a node, 128 +
the signal for a tool, and no traceback. The modules keep their own
``main``.
"""

import importlib

from musculo_ros.nodes import shutdown


def _run(module, argv=None):
    shutdown.install()
    return shutdown.settled(importlib.import_module(module).main(argv))


def _run_tool(module):
    shutdown.install_for_tool()
    return shutdown.settled(importlib.import_module(module).main())


def analyze_bag():
    """``ros2 run musculo_ros analyze_bag``."""
    return _run_tool('musculo_ros.tools.analyze_bag')


def basin_map():
    """``ros2 run musculo_ros basin_map``."""
    return _run_tool('musculo_ros.tools.basin_map')


def closed_loop_demo():
    """``ros2 run musculo_ros closed_loop_demo``."""
    return _run_tool('musculo_ros.tools.closed_loop_demo')


def rig_description():
    """``ros2 run musculo_ros rig_description``."""
    return _run_tool('musculo_ros.tools.rig_description')


def design_sweep():
    """``ros2 run musculo_ros design_sweep``."""
    return _run_tool('musculo_ros.tools.design_sweep')


def stability_map():
    """``ros2 run musculo_ros stability_map``."""
    return _run_tool('musculo_ros.tools.stability_map')


def stability_report():
    """``ros2 run musculo_ros stability_report``."""
    return _run_tool('musculo_ros.tools.stability_report')


def commander():
    """``ros2 run musculo_ros commander``."""
    return _run('musculo_ros.nodes.commander')


def encoder_driver():
    """``ros2 run musculo_ros encoder_driver``."""
    return _run('musculo_ros.nodes.encoder_driver')


def recorder():
    """``ros2 run musculo_ros recorder``."""
    return _run('musculo_ros.nodes.recorder')


def rig_view():
    """``ros2 run musculo_ros rig_view``."""
    return _run('musculo_ros.nodes.rig_view')


def sim_rig():
    """``ros2 run musculo_ros sim_rig``."""
    return _run('musculo_ros.nodes.sim_rig')


def stability_monitor():
    """``ros2 run musculo_ros stability_monitor``."""
    return _run('musculo_ros.nodes.stability_monitor')
