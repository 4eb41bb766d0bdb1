"""
musculo_ros: the one-link, two-muscle rig with routing points, in ROS 2.

The mathematics (``model``, ``stability``, ``dynamics``, ``convergence``,
``config``) imports no ROS; the nodes (``commander``, ``sim_rig``,
``stability_monitor``) are thin shells over it.
"""
