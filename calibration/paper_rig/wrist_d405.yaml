# RealSense D405 colour stream on the wrist, 424x240. ROS camera_info YAML.
# The synthetic rig publishes it on /camera_wrist/color/camera_info; the example
# rig config reads the wrist intrinsics from that topic.
image_width: 424
image_height: 240
camera_name: wrist
camera_matrix:
  rows: 3
  cols: 3
  data: [217.6, 0.0, 212.3, 0.0, 217.4, 119.6, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.0512, 0.0418, 0.0002, -0.0003, -0.0097]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [217.6, 0.0, 212.3, 0.0, 0.0, 217.4, 119.6, 0.0, 0.0, 0.0, 1.0, 0.0]
