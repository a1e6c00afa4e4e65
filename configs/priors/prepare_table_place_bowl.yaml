# The shipped object-object prior of PrepareTable's place_bowl phase: models/priors/prepare_table_place_bowl/.
# Data: trajectories the video pipeline extracted from the project's synthetic S1/S2 demos (never their ground truth):
#   h2a make-demos --task prepare_table --phase place_bowl --variants S1,S2 --n 16 --layout-offset 0 --out data/demos/prepare_table_place_bowl
#   (that run stopped at S2 seed 3, which no sampled camera saw; make-demos now skips such a seed:)
#   h2a make-demos --task prepare_table --phase place_bowl --variants S2 --n 13 --seed 3 --layout-offset 0 --out data/demos/prepare_table_place_bowl
# (--layout-offset 0: these demos share their layouts with trials of seeds 0-15; evaluate this prior on
# seeds >= 100 for layouts it never saw, see the README.)
#   h2a dataset build data/demos/prepare_table_place_bowl --out data/priors/prepare_table_place_bowl --jobs 1
# Code: these commands reproduce this prior's demos and data with the code of commit 7bd70f1 (session 7). Session 8
# changed what make-demos and dataset build produce: a demo camera must see the target's whole bounding box
# (3 of these demos get another camera), and the extraction keeps an object's largest connected cluster instead of the points within 3x the
# median distance of its median point. The prior was not rebuilt in session 8.
data: data/priors/prepare_table_place_bowl
out: models/priors/prepare_table_place_bowl
prior:
  kind: object_object
  horizon: 16
  num_points: 128
  point_scale: 0.1
  encoder: {kind: pointnet, feature_dim: 256, hidden: [32, 64, 128]}
  unet: {down_dims: [32, 64], kernel_size: 5, n_groups: 8, time_embed_dim: 64, blocks_per_level: 1}
  diffusion: {num_train_steps: 100, num_inference_steps: 20, schedule: squaredcos_cap_v2, sampler: ddpm, clip_x0: 4.0}
augment: {rotation: yaw, target_rotation: shared, yaw_range_deg: 180.0, translation_std: 0.0}
train:
  batch_size: 64
  steps: 6000
  lr: 1.0e-3
  lr_warmup_steps: 100
  ema_decay: 0.999
  checkpoint_every: 1000
  eval_every: 500
  seed: 0
  device: auto
  num_threads: 1       # 1: on a shared or small machine, 2 threads contend badly
