# The shipped object-object prior of HangMugTree's hang phase: models/priors/hang_mug_tree_hang/.
# Data: trajectories the video pipeline extracted from the project's synthetic S1/S2 demos (never their ground truth):
#   h2a make-demos --task hang_mug_tree --variants S1,S2 --n 64 --out data/demos/hang_mug_tree
#   h2a dataset build data/demos/hang_mug_tree --out data/priors/hang_mug_tree_hang --jobs 2
# (session 7: 64 demos per variant, not 16; the branch rests in the middle of the handle's hole, not in the
# mug's wall; and no demo shares its layout with an evaluated trial, make-demos --layout-offset.)
# The mug is no rotationally symmetric tool (its handle goes onto the branch) and the tree is no symmetric
# target: both frames turn together (one rigid change of the scene) so the handle-to-branch relation holds.
data: data/priors/hang_mug_tree_hang
out: models/priors/hang_mug_tree_hang
prior:
  kind: object_object
  horizon: 16
  num_points: 256
  point_scale: 0.1
  encoder: {kind: pointnet, feature_dim: 256, hidden: [32, 64, 128]}
  unet: {down_dims: [32, 64], kernel_size: 5, n_groups: 8, time_embed_dim: 64, blocks_per_level: 1}
  diffusion: {num_train_steps: 100, num_inference_steps: 20, schedule: squaredcos_cap_v2, sampler: ddpm, clip_x0: 4.0}
augment: {rotation: yaw, target_rotation: shared, yaw_range_deg: 180.0, translation_std: 0.0}
train:
  batch_size: 64
  steps: 10000
  lr: 1.0e-3
  lr_warmup_steps: 100
  ema_decay: 0.999
  checkpoint_every: 1000
  eval_every: 500
  seed: 0
  device: auto
  num_threads: 1       # 1: on a shared or small machine, 2 threads contend badly
