# PrepareTable: put the bowl onto the plate, then the cookie box into the bowl.
# Top-level keys are scenarios (variants); keys starting with "_" hold shared parts (YAML anchors).
# World frame: origin at the Panda's base on the table top, +x away from the robot, +z up.
# Objects are named by their role: `plate` (target of the first stack), `bowl` (tool, then target),
# `cookie_box` (tool of the second stack); any other object is context (an obstacle).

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
  task: prepare_table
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
  description: The standard bowl on the left, the plate straight ahead, the cookie box on the right.
  objects:
    - {name: plate, model: plate, x: 0.58, y: 0.0, yaw_deg: 0.0}
    - {name: bowl, model: bowl, x: 0.40, y: 0.26, yaw_deg: 0.0}
    - {name: cookie_box, model: cookie_box, x: 0.40, y: -0.26, yaw_deg: 0.0}

S2:
  <<: *common
  variant: S2
  description: A wide, shallow bowl on the right, the plate on the left, the cookie box between them, turned.
  objects:
    - {name: plate, model: plate, x: 0.50, y: 0.26, yaw_deg: 0.0}
    - {name: bowl, model: bowl_wide, x: 0.58, y: -0.22, yaw_deg: 0.0}
    - {name: cookie_box, model: cookie_box, x: 0.40, y: 0.00, yaw_deg: 90.0}

OOD:
  <<: *common
  variant: OOD
  description: >-
    A deep bowl and the cookie box on the left, the plate on the right with a kettle behind it, its spout
    pointing at the plate (held out: new bowl shape, mirrored layout, an obstacle next to the target).
  objects:
    - {name: plate, model: plate, x: 0.50, y: -0.20, yaw_deg: 0.0}
    - {name: bowl, model: bowl_deep, x: 0.40, y: 0.20, yaw_deg: 0.0}
    - {name: cookie_box, model: cookie_box, x: 0.62, y: 0.14, yaw_deg: 0.0}
    - {name: kettle, model: kettle, x: 0.76, y: -0.36, yaw_deg: 150.0, fixed: true, randomize_xy_m: 0.03, randomize_yaw_deg: 20.0}
