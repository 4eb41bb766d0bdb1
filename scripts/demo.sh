#!/usr/bin/env bash
# The main job: the paper's four cases in closed loop over DDS, faster than real time.
# Run inside the install tree (source install/setup.bash first; `make demo` does).
set -euo pipefail
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
# ROS_DOMAIN_ID: as given, or one that no other run on this machine holds
# (closed_loop_demo claims it).
# Where `ros2 run musculo_ros <exe>` looks: <prefix>/lib/musculo_ros.
prefix=$(python -c 'from ament_index_python.packages import get_package_prefix as p; print(p("musculo_ros"))')
# Every case is recorded into a bag of its own under log/demo-bags/ and analysed.
bags="log/demo-bags/$(date -u +%Y-%m-%dT%H-%M-%S)-$$"
"$prefix/lib/musculo_ros/closed_loop_demo" --bags "$bags" "$@"
