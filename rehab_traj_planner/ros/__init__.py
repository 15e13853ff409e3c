"""The ROS 2 layer: nodes, parameters, message conversion and bags; only it imports rclpy."""
