# encoder_driver for an encoder behind a custom microcontroller that sends
# the frame described by a DBC file (the sample config/joint_encoder.dbc:
# message JointEncoder, 0x190, signal position_counts, signed 32 bit).
# rig.launch.py gives encoder.dbc_file (its dbc_file argument, the installed
# sample by default); with ros2 run: -p encoder.dbc_file:=/path/to/file.dbc
/**:
  ros__parameters:
    can:
      interface: socketcan
      channel: can0
      bitrate: 1000000
      options: ''
    encoder:
      protocol: dbc
      dbc_file: ''             # rig.launch.py dbc_file:=... (default: the sample)
      dbc_message: JointEncoder
      dbc_signal: position_counts
      counts_per_revolution: 4000    # a 1000-line quadrature encoder, 4 counts a line
      direction: 1
      zero_offset: 0.0
      zero_reference: -0.8726646259971648
      range_counts: 0
      velocity_cutoff: 50.0
      timeout: 0.5
