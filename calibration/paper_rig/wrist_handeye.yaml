# Hand-eye calibration of the D405 wrist camera in easy_handeye's result format:
# eye on hand, transformation = T_effector_camera (camera optical frame).
eye_on_hand: true
robot_base_frame: panda_link0
robot_effector_frame: panda_hand
tracking_base_frame: camera_wrist_color_optical_frame
tracking_marker_frame: aruco_marker
transformation:
  x: 0.065
  y: 0.0
  z: 0.015
  qx: -0.217555
  qy: -0.217555
  qz: 0.672807
  qw: 0.672807
