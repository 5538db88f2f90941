# RealSense D435 colour camera over the robot's right shoulder, 640x480.
# ROS camera_info YAML (as camera_calibration writes it).
image_width: 640
image_height: 480
camera_name: right_shoulder
camera_matrix:
  rows: 3
  cols: 3
  data: [613.8, 0.0, 318.9, 0.0, 613.6, 243.0, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0871, -0.1894, -0.0006, 0.0005, 0.0792]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [613.8, 0.0, 318.9, 0.0, 0.0, 613.6, 243.0, 0.0, 0.0, 0.0, 1.0, 0.0]
