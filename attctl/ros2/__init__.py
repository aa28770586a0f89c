"""`attctl ros2`: a ROS 2 node bridging the vehicle's Zenoh telemetry and its offboard MAVLink link to standard
ROS 2 messages (the only package that imports rclpy; the `ros2` extra). See docs/ros2.md.

`frames` and `mapping` are pure (no rclpy, no I/O) and carry the conversions; `vehicle` is the MAVLink side
(commands, parameters), `node` the rclpy side, `cli` the command line.
"""
