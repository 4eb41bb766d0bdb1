"""
musculo_ros: the one-link, two-muscle rig with routing points, in ROS 2.

- ``musculo_ros.core``: the mathematics and the decisions (model, theory,
  dynamics, the monitor's rules, parameters); imports no ROS.
- ``musculo_ros.nodes``: the nodes (``commander``, ``sim_rig``,
  ``stability_monitor``), thin shells over the core, and their ROS support
  (the wire contract in ``topics``, parameters, shutdown).
- ``musculo_ros.tools``: ``stability_report``, ``closed_loop_demo`` and the
  process harness that runs the nodes in closed loop.
"""
