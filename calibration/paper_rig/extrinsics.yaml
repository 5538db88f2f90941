# Fixed camera mounts of the paper rig. Each entry is T_parent_child: it maps
# coordinates in the child frame to the parent frame. Children are camera OPTICAL
# frames (z forward, x right, y down). Rotation is a unit quaternion [qx, qy, qz, qw].
# Format documented in docs/calibration.md.
left_shoulder:
  parent: panda_link0
  child: camera_left_color_optical_frame
  translation: [0.0, 0.5, 0.68]
  rotation: [-0.348693, 0.819017, -0.419245, 0.178491]
right_shoulder:
  parent: panda_link0
  child: camera_right_color_optical_frame
  translation: [0.0, -0.5, 0.68]
  rotation: [-0.819017, 0.348693, -0.178491, 0.419245]
