"""Peer models: other simulators of the rig, to compare with (no ROS; not run by any node)."""
