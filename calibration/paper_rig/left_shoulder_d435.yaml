# RealSense D435 colour camera over the robot's left shoulder, 640x480.
# ROS camera_info YAML (as camera_calibration writes it). Example calibration of the
# TAP-VLA paper's rig, used by `tapvla synth` and examples/paper_rig.yaml.
image_width: 640
image_height: 480
camera_name: left_shoulder
camera_matrix:
  rows: 3
  cols: 3
  data: [615.2, 0.0, 322.4, 0.0, 615.0, 238.1, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0905, -0.2010, 0.0004, -0.0008, 0.0870]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [615.2, 0.0, 322.4, 0.0, 0.0, 615.0, 238.1, 0.0, 0.0, 0.0, 1.0, 0.0]
