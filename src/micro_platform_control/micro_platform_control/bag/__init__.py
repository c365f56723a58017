"""rosbag2-compatible MCAP bags: writing (recorder) and fast reading (analysis); no rclpy."""
