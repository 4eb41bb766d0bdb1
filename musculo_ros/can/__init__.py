"""CAN: the encoder protocols and their codecs, the bus, a simulated encoder (no ROS)."""
