"""The rclpy nodes of lhd_smpc: glue between ROS topics and the ROS-free core."""
