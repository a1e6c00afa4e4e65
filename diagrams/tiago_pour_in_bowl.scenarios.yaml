# PourInBowl on TIAGo (robot.kind: tiago): the Panda's scenarios (same objects, same randomisation)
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
  task: pour_in_bowl
  cameras: *cameras
  task_params:
    num_particles: 20
    particle_radius: 0.007
    particle_mass: 0.003
    success_fraction: 0.8
    trim_threshold_m: 0.18
    trim_end_still_s: 0.3  # demos hold the pour, then un-tilt and withdraw: the hold ends the skill

S1:
  <<: *common
  variant: S1
  description: A plain cup on the left, the standard bowl on the right.
  objects:
    - {name: container, model: cup, x: 0.45, y: 0.20, yaw_deg: 0.0}
    - {name: bowl, model: bowl, x: 0.55, y: -0.14, yaw_deg: 0.0}

S2:
  <<: *common
  variant: S2
  description: A tall cup on the right, a wide bowl on the left, further out.
  task_params:
    num_particles: 16
    particle_radius: 0.007
    particle_mass: 0.003
    success_fraction: 0.8
    trim_threshold_m: 0.18
    trim_end_still_s: 0.3  # demos hold the pour, then un-tilt and withdraw: the hold ends the skill
  objects:
    - {name: container, model: cup_tall, x: 0.42, y: -0.22, yaw_deg: 0.0}
    - {name: bowl, model: bowl_wide, x: 0.60, y: 0.10, yaw_deg: 0.0}

OOD:
  <<: *common
  variant: OOD
  description: A cup with a handle, a deep bowl and a kettle standing beside the bowl (held out).
  task_params:
    num_particles: 24
    particle_radius: 0.007
    particle_mass: 0.003
    success_fraction: 0.8
    trim_threshold_m: 0.18
    trim_end_still_s: 0.3  # demos hold the pour, then un-tilt and withdraw: the hold ends the skill
  objects:
    - {name: container, model: cup_handle, x: 0.50, y: 0.24, yaw_deg: 90.0}
    - {name: bowl, model: bowl_deep, x: 0.58, y: -0.06, yaw_deg: 0.0}
    - {name: kettle, model: kettle, x: 0.62, y: -0.30, yaw_deg: 0.0, fixed: true, randomize_xy_m: 0.03, randomize_yaw_deg: 20.0}
