# The shipped agent-object (grasp) prior of the Panda hand: models/priors/panda_agent_object/.
# Data: grasps verified in Drake simulation, made by
#   h2a gen-grasps --hand panda --objects cup,cup_tall,cup_handle,mug,bowl,bowl_wide,cookie_box --n 40 --out data/dro_panda_v2 --jobs 1 --augment 8
#   h2a grasp-dataset data/dro_panda_v2 --out data/priors/panda_grasps_v2
# (OOD-only objects such as bowl_deep are left out.) 8000 steps: at 2500 the samples had not yet
# separated the two grasp modes (rim pinch, 0.4 cm wide; whole cup from above, 6.5 cm).
data: data/priors/panda_grasps_v2
out: models/priors/panda_agent_object
prior:
  kind: agent_object
  hand: panda
  horizon: 16
  num_points: 128
  point_scale: 0.1
  encoder: {kind: pointnet, feature_dim: 256, hidden: [32, 64, 128]}
  unet: {down_dims: [32, 64], kernel_size: 5, n_groups: 8, time_embed_dim: 64, blocks_per_level: 1}
  diffusion: {num_train_steps: 100, num_inference_steps: 20, schedule: squaredcos_cap_v2, sampler: ddpm, clip_x0: 4.0}
augment: {rotation: yaw, target_rotation: yaw, yaw_range_deg: 180.0, translation_std: 0.0}
train:
  batch_size: 64
  steps: 8000
  lr: 1.0e-3
  lr_warmup_steps: 100
  ema_decay: 0.999
  checkpoint_every: 1000
  eval_every: 250
  seed: 0
  device: auto
  num_threads: 1
