# Rig config of the TAP-VLA paper's setup: a Franka Panda with two GelSight Mini
# fingers, two RealSense D435 over the shoulders and a D405 on the wrist.
# It matches what `tapvla synth` records. Paths starting with `pkg:` name files
# shipped with tapvla-convert; other relative paths are taken from this file's folder.
version: 1
fps: 10                       # dataset frame rate (the paper records at about 10 Hz)

robot:
  urdf: pkg:calibration/franka_panda_gelsight.urdf
  base_frame: panda_link0
  arm_joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
  finger_joint: panda_finger_joint1   # prismatic; the other finger mimics it
  finger_joint_per_width: 0.5         # finger joint value = 0.5 * gripper width

joint_state:
  topic: /joint_states
  type: sensor_msgs/msg/JointState
  field: position             # JointState: matched by the names in robot.arm_joints
  stamp: header               # header | log
  policy: interpolate         # interpolate | hold | nearest
  tolerance_s: 0.05

gripper:
  width:
    topic: /franka_gripper/joint_states
    type: sensor_msgs/msg/JointState
    field: position
    reduce: sum               # the two finger positions add up to the width
    stamp: header
    policy: corners           # linear, but starts and stops placed where the straight runs meet (docs/sync.md)
    tolerance_s: 0.1
  command:
    topic: /teleop/gripper_command
    type: std_msgs/msg/Float64
    field: data               # 1 = close, 0 = open
    stamp: log
    policy: hold
    tolerance_s: 1.0
  grasped:
    source: command           # command | width
    threshold: 0.5
    when: above               # grasped when the value is above (or below) the threshold
  settle_s: 0.6               # base images are reset this long after a grasp change (the squeeze has settled)

cameras:
  - name: left_shoulder
    topic: /camera_left/color/image_raw/compressed
    type: sensor_msgs/msg/CompressedImage
    stamp: header
    policy: nearest
    tolerance_s: 0.05
    intrinsics: {file: pkg:calibration/paper_rig/left_shoulder_d435.yaml}
    mount: {file: pkg:calibration/paper_rig/extrinsics.yaml, key: left_shoulder}
  - name: right_shoulder
    topic: /camera_right/color/image_raw/compressed
    type: sensor_msgs/msg/CompressedImage
    stamp: header
    policy: nearest
    tolerance_s: 0.08
    intrinsics: {file: pkg:calibration/paper_rig/right_shoulder_d435.yaml}
    mount: {file: pkg:calibration/paper_rig/extrinsics.yaml, key: right_shoulder}
  - name: wrist
    topic: /camera_wrist/color/image_raw
    type: sensor_msgs/msg/Image
    stamp: header
    policy: nearest
    tolerance_s: 0.08
    intrinsics: {camera_info_topic: /camera_wrist/color/camera_info}
    mount: {file: pkg:calibration/paper_rig/wrist_handeye.yaml, format: easy_handeye}

tactile:
  - name: left
    topic: /gelsight_left/image_raw
    type: sensor_msgs/msg/Image
    stamp: header
    policy: nearest
    tolerance_s: 0.05
    link: panda_leftfinger
    T_link_sensor: {translation: [0.0, 0.0, 0.045], rotation: [0.7071067811865476, 0.0, 0.0, 0.7071067811865476]}
    image: {width: 320, height: 240}
    m_per_px: 5.8e-5          # GelSight Mini: 18.6 mm over 320 px
    axes: {u: "+x", v: "-y"}  # image columns run along sensor +x, rows along sensor -y
    grid: {rows: 6, cols: 8}
    # The default flow, written out: Farneback at a quarter of the image size, the window at the
    # (quartered) marker spacing, ~1 ms a pair so the online step fits 5 ms; for offline-only
    # rigs `{method: farneback_half, winsize: 15}` is ~3x slower and closer on real markers
    # (docs/flow_parameters.md). Offline and online must use the same setting.
    flow: {method: farneback, scale: 0.25, pyr_scale: 0.5, levels: 3, winsize: 7, iterations: 3, poly_n: 5, poly_sigma: 1.1}
  - name: right
    topic: /gelsight_right/image_raw
    type: sensor_msgs/msg/Image
    stamp: header
    policy: nearest
    tolerance_s: 0.05
    link: panda_rightfinger
    T_link_sensor: {translation: [0.0, 0.0, 0.045], rotation: [0.0, 0.7071067811865476, 0.7071067811865476, 0.0]}
    image: {width: 320, height: 240}
    m_per_px: 5.8e-5
    axes: {u: "+x", v: "-y"}
    grid: {rows: 6, cols: 8}
    flow: {method: farneback, scale: 0.25, pyr_scale: 0.5, levels: 3, winsize: 7, iterations: 3, poly_n: 5, poly_sigma: 1.1}

action:
  joints: delta_next          # delta_next: q[t+1] - q[t] | none
  gripper: command            # the binary gripper command (1 close, 0 open)

sync:
  stale_policy: drop          # drop | split | fail: what happens to a frame whose stream is stale
  # Defaults of the other rules for flawed streams (docs/sync.md):
  # start: all_streams        # or first_message: the grid starts at the first message, earlier frames are stale
  # min_episode_frames: 10    # shorter episodes are refused (a policy trains on chunks of 10 actions)
  # clock_jump_s: 1.0         # a header clock stepping against the log clock by more fails the recording
  # and per tactile sensor: silent_policy: split  (hold | invalid | split: a sensor silent for some frames)

task:
  source: filename            # filename | metadata | map
  pattern: '^(?P<task>[a-z]+)_'
  instructions:
    medicine: "put the medicine bottle in the orange container if it is full, in the blue one if it is empty"
    balance: "balance the bar on the block"
    gear: "put the gear on the peg"
    plug: "insert the plug into the socket"

annotation:
  drawn_length_m: 0.012       # the p95 shear is drawn this long on the gel
  percentile: 95
  clip_factor: 2.0
