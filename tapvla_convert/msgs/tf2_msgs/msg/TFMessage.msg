# tf2_msgs/TFMessage, for type stores that lack it (rosbags' ROS 1 Noetic store).
geometry_msgs/TransformStamped[] transforms
