# encoder_driver for a CANopen rotary encoder (CiA 406) on SocketCAN can0 at
# 1 Mbit/s. Give it together with the rig's parameter file:
#   ros2 launch musculo_ros rig.launch.py encoder_params:=<this file>
# or ros2 run musculo_ros encoder_driver --ros-args --params-file <this file>.
# Change counts_per_revolution, direction and node_id to your encoder's;
# zero_offset is set by the zero service (see README, "Bringing up the rig").
/**:
  ros__parameters:
    can:
      interface: socketcan     # any python-can interface: pcan, kvaser, slcan, ...
      channel: can0
      bitrate: 1000000         # bit/s; SocketCAN takes it from `ip link`, not from here
      options: ''
    encoder:
      protocol: cia406
      node_id: 1
      nmt_start: true          # NMT "start remote node" at start-up and after a reboot
      cyclic_period_ms: 2      # TPDO1 every 2 ms (object 0x6200): 500 Hz
      signed: false            # U32 position; true for vendors that send I32
      heartbeat_ms: 100        # written to 0x1017: reboots show in the heartbeat
      sdo_timeout: 1.0         # s for each SDO answer, one retry; raise it behind a slow adapter
      counts_per_revolution: 16384   # a 14-bit single-turn resolution
      direction: 1             # -1 if the angle grows the wrong way
      zero_offset: 0.0         # rad; the zero service writes it
      zero_reference: -0.8726646259971648   # rad: the held start angle -5 pi/18
      range_counts: 0          # the counter's wrap value (e.g. 33554432 = 2^25); 0: never wraps
      velocity_cutoff: 50.0    # Hz, low-pass filter on the velocity
      timeout: 0.5             # s without a position frame: ERROR
