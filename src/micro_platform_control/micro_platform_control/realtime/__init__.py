"""The real-time inner loop (ROS-free): one call per sample beside the I/O, absolute deadlines,
overrun supervision."""
