"""The ROS 1 transport (rospy): imported only when a dVRK backend or ``spm dvrk-sim`` starts."""
