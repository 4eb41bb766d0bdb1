<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>musculo_ros</name>
  <version>0.1.0</version>
  <description>
    Drives and simulates a one-link, two-muscle musculoskeletal rig with routing
    points under feed-forward control (Kosugi, Kino, Goto, Matsutani: "Stability
    conditions of an ODE arising in human motion and its numerical simulation"):
    the rig model, the paper's stability theorem and the exact local criterion,
    a simulated rig, a commander and a stability monitor.
  </description>
  <maintainer email="dev@musculo-ros.org">musculo_ros developers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- Run time: the nodes, the tools and the launch files. Each key is in
       ros/rosdistro (rosdep/python.yaml or a ROS package); test/test_dependencies.py
       keeps them in step with requirements.txt. mcap, foxglove-sdk, dask, distributed and
       pyarrow (design_sweep) have no key, not even a -pip one: pip install them. Checked
       against ros/rosdistro 8468e88 (2026-08-22). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>rviz2</exec_depend>
  <exec_depend>rqt_plot</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>canopen-pip</exec_depend>
  <exec_depend>python3-cantools-pip</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-msgpack</test_depend>
  <test_depend>python3-mujoco-pip</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>python3-yourdfpy-pip</test_depend>
  <!-- python3-websockets is Debian's and Ubuntu's python3-websockets: 10.4 on bookworm,
       while test_foxglove_view's client (websockets.asyncio.client) needs websockets 13 or
       later, and rosdistro has no -pip key for it: pip install websockets there. -->
  <test_depend>python3-websockets</test_depend>
  <test_depend>python3-protobuf</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
