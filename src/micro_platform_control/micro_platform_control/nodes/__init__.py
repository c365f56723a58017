"""Thin rclpy nodes of micro_platform_control: fine_controller, kinematics, recorder."""
