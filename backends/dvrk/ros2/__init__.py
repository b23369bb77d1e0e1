"""The ROS 2 transport (rclpy): imported only when a dVRK backend or ``spm dvrk-sim`` starts with ROS 2."""
