# HangMugTree: grasp a mug and hang it by its handle on a branch of a mug tree (branch chosen at plan time).
# Top-level keys are scenarios (variants); keys starting with "_" hold shared parts (YAML anchors).
# World frame: origin at the Panda's base on the table top, +x away from the robot, +z up.
# The tree is welded to the table. Its per-trial randomisation is smaller than the mug's (±5 cm, ±30°)
# so that some branch stays in the Panda's comfortable workspace; the mug gets the paper's ±0.1 m, ±30°.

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

_common: &common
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
