# The real Franka cell: PourInBowl S1 with the station's backend on hardware, through LCM.
#
# `h2a sim-robot` serves this file's backend from the simulation (the objects, robot, cameras and table
# below are what it simulates: PourInBowl S1 of pour_in_bowl.scenarios.yaml); against a real robot the
# same file configures the controller, with `lcm_url` the network's, and the camera calibration the cell's
# (see the README, "Running on a real Franka"). World frame: origin at the Panda's base on the table top,
# +x away from the robot, +z up.

_cameras: &cameras  # what the sim robot renders (they match the calibration below)
  - name: camera0
    eye: [1.15, 0.55, 0.65]
    target: [0.5, 0.0, 0.05]
  - name: camera1
    eye: [1.10, -0.60, 0.60]
    target: [0.5, 0.0, 0.05]
  - name: camera2
    eye: [0.35, 0.0, 1.05]
    target: [0.55, 0.0, 0.0]

_hardware: &hardware
  # drake-franka-driver's default channels (franka_driver --control_mode=position; franka_hand_driver).
  lcm_url: "udpm://239.255.76.67:7667?ttl=0"
  arm_command_channel: PANDA_COMMAND
  arm_status_channel: PANDA_STATUS
  hand_command_channel: PANDA_HAND_COMMAND
  hand_status_channel: PANDA_HAND_STATUS
  command_period_s: 0.002
  status_wait_s: 5.0
  camera_wait_s: 5.0
  # Watchdog: hold the last measured position when the status is older than this, or the robot's own
  # tracking error (q_d - q) exceeds this.
  status_timeout_s: 0.05
  max_tracking_error_rad: 0.1
  # Limits enforced before any command is sent.
  joint_limit_margin_rad: 0.02
  velocity_limit_scale: 1.0
  workspace_min: [0.15, -0.6, 0.01]
  workspace_max: [0.85, 0.6, 0.9]
  hand_move_force_n: 40.0
  hand_squeeze_force_n_per_m: 2000.0
  hand_max_force_n: 70.0
  sim_status_period_s: 0.002
  sim_camera_period_s: 0.1
  # Calibration: X_WC of each colour optical frame (+z forward, +x right, +y down) and its intrinsics;
  # depth is aligned to colour. These are the sim robot's cameras; replace them with the cell's.
  cameras:
    - name: camera0
      source: lcm
      channel: DRAKE_RGBD_CAMERA_IMAGES_camera0
      X_WC:
        translation: [1.15, 0.55, 0.65]
        rotation: !Rpy {deg: [-125.170985, 0.0, 130.236358]}
      width: 640
      height: 480
      fx: 615.0
      fy: 615.0
      cx: 319.5
      cy: 239.5
    - name: camera1
      source: lcm
      channel: DRAKE_RGBD_CAMERA_IMAGES_camera1
      X_WC:
        translation: [1.10, -0.60, 0.60]
        rotation: !Rpy {deg: [-122.950549, 0.0, 45.0]}
      width: 640
      height: 480
      fx: 615.0
      fy: 615.0
      cx: 319.5
      cy: 239.5
    - name: camera2
      source: lcm
      channel: DRAKE_RGBD_CAMERA_IMAGES_camera2
      X_WC:
        translation: [0.35, 0.0, 1.05]
        rotation: !Rpy {deg: [-169.215702, 0.0, -90.0]}
      width: 640
      height: 480
      fx: 615.0
      fy: 615.0
      cx: 319.5
      cy: 239.5

pour_in_bowl_S1:
  task: pour_in_bowl
  variant: S1
  description: PourInBowl S1 on the Franka through LCM (a plain cup on the left, the standard bowl on the right).
  cameras: *cameras
  task_params:
    num_particles: 20
    particle_radius: 0.007
    particle_mass: 0.003
    success_fraction: 0.8
  objects:
    - {name: container, model: cup, x: 0.45, y: 0.20, yaw_deg: 0.0}
    - {name: bowl, model: bowl, x: 0.55, y: -0.14, yaw_deg: 0.0}
  backend: !Hardware
    <<: *hardware
