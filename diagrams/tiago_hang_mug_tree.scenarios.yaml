# HangMugTree on TIAGo (robot.kind: tiago): the Panda's scenarios (same objects, same randomisation)
# with the mobile manipulator standing on the floor away from the table.
# Top-level keys are scenarios (variants); keys starting with "_" hold shared parts (YAML anchors).
# World frame as the Panda's: origin on the table top above the Panda's base position, +x away from the robot, +z up.

_cameras: &cameras
  - name: camera0
    eye: [1.15, 0.55, 0.65]
    target: [0.5, 0.0, 0.05]
  - name: camera1
    eye: [1.10, -0.60, 0.60]
    target: [0.5, 0.0, 0.05]
  - name: camera2
    eye: [0.35, 0.0, 1.05]
    target: [0.55, 0.0, 0.0]

# TIAGo on the floor 0.9 m behind the table's near edge line x = 0 (the Panda's base): tiago_base_origin at
# x = -0.9 m, on the floor (z = -0.75 m), facing +x. The objects are 1.3-1.5 m away, out of the arm's reach
# (about 0.9 m from the base centre at full torso lift): the robot has to drive its base to the table.
# q0 is its home (h2a_drake.robots.tiago.Q_HOME): base at its origin, torso 0.15 m, the arm folded.
_tiago: &tiago
  kind: tiago
  X_WBase:
    translation: [-0.9, 0.0, -0.75]
  q0: [0.0, 0.0, 0.0, 0.15, 0.30, -1.35, -0.45, 2.00, -1.60, 1.30, 0.0]
  hand_kp: 1500.0
  hand_kd: 40.0
  hand_open_width: 0.14

# A table 0.8 m deep (x from 0.15 to 0.95 m) rather than the Panda's 1.4 m, whose near half the Panda
# stands on: the mobile base drives up to its edge (it fits under the top, not past the torso column).
_table: &table
  table_size: [0.8, 1.4, 0.05]
  table_center_xy: [0.55, 0.0]

_common: &common
  robot: *tiago
  <<: *table
  task: hang_mug_tree
  cameras: *cameras
  task_params:
    settle_time_s: 2.0
    trim_threshold_m: 0.18
    trim_end_still_s: 0.3  # the held final pose ends the skill, not the hand withdrawing after release
  # SAP's near-rigid regularisation at 0.1 (Drake's default 1.0): under 1.0 a held mug or bowl crept round in
  # the pinch, against gravity (see h2a_drake.config.Scenario.plant_config).
  plant_config:
    sap_near_rigid_threshold: 0.1

S1:
  <<: *common
  variant: S1
  description: A two-branch tree on the right, the mug on the left with its handle facing away from the robot.
  objects:
    - {name: mug, model: mug, x: 0.45, y: 0.20, yaw_deg: 25.0}
    - {name: tree, model: mug_tree_2, x: 0.55, y: -0.15, yaw_deg: 90.0, fixed: true, randomize_xy_m: 0.05}

S2:
  <<: *common
  variant: S2
  description: A three-branch tree on the left, the mug on the right.
  objects:
    - {name: mug, model: mug, x: 0.50, y: -0.22, yaw_deg: -25.0}
    - {name: tree, model: mug_tree_3, x: 0.60, y: 0.18, yaw_deg: 0.0, fixed: true, randomize_xy_m: 0.05}

OOD:
  <<: *common
  variant: OOD
  description: A four-branch tree straight ahead, the mug on the left turned sideways, a kettle on the right (held out).
  objects:
    - {name: mug, model: mug, x: 0.45, y: 0.27, yaw_deg: 60.0}
    - {name: tree, model: mug_tree_4, x: 0.62, y: -0.05, yaw_deg: 45.0, fixed: true, randomize_xy_m: 0.05}
    - {name: kettle, model: kettle, x: 0.40, y: -0.28, yaw_deg: 0.0, fixed: true, randomize_xy_m: 0.03, randomize_yaw_deg: 20.0}
