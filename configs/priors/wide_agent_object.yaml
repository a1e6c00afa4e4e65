# The agent-object (grasp) prior of the wide gripper (TIAGo's hand, h2a_drake.robots.tiago):
# models/priors/wide_agent_object/. Same model, augmentation and optimiser as the Panda hand's
# (configs/priors/panda_agent_object.yaml); the hand, its data and the step count differ.
# Data: grasps of the wide gripper verified in Drake simulation (approach, close, lift, shake), made by
#   h2a gen-grasps --hand wide --objects cup,cup_tall,cup_handle,mug,bowl,cookie_box --n 80 --out data/dro_wide --jobs 1 --augment 8
#   h2a grasp-dataset data/dro_wide --out data/priors/wide_grasps
# then trained by
#   h2a train configs/priors/wide_agent_object.yaml
# (12000 steps: 522 s on one CPU thread; bit-identical when re-run. 12000 rather than the Panda's 2500: the
# data hold 3x the grasps; 5000 steps gave held-out loss 0.050, eval-prior 3.9 cm / 45 deg / width 25 mm.)
data: data/priors/wide_grasps
out: models/priors/wide_agent_object
prior:
  kind: agent_object
  hand: wide
  horizon: 16
  num_points: 128
  point_scale: 0.1
  encoder: {kind: pointnet, feature_dim: 256, hidden: [32, 64, 128]}
  unet: {down_dims: [32, 64], kernel_size: 5, n_groups: 8, time_embed_dim: 64, blocks_per_level: 1}
  diffusion: {num_train_steps: 100, num_inference_steps: 20, schedule: squaredcos_cap_v2, sampler: ddpm, clip_x0: 4.0}
augment: {rotation: yaw, target_rotation: yaw, yaw_range_deg: 180.0, translation_std: 0.0}
train:
  batch_size: 64
  steps: 12000
  lr: 1.0e-3
  lr_warmup_steps: 100
  ema_decay: 0.999
  checkpoint_every: 500
  eval_every: 250
  seed: 0
  device: auto
  num_threads: 1
