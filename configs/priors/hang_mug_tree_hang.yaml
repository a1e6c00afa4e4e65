# The shipped object-object prior of HangMugTree's hang phase: models/priors/hang_mug_tree_hang/.
# Data: trajectories the video pipeline extracted from the project's synthetic S1/S2 demos (never their ground truth):
#   h2a make-demos --task hang_mug_tree --variants S1 --n 64 --out data/demos/hang_mug_tree
#   h2a make-demos --task hang_mug_tree --variants S2 --n 64 --out data/demos/hang_mug_tree
#   h2a dataset build data/demos/hang_mug_tree --out data/priors/hang_mug_tree_hang --jobs 2
# (the two make-demos may run at once, into separate folders that are then merged.)
# Session 8: until then every demo's tree cloud ended 9-24 cm up, at most at a branch's root: the extraction's outlier
# filter dropped points beyond 3x the median distance from the median point, and a tree's points lie mostly on
# its base. The prior had hardly seen a branch. The extraction now keeps the object's largest connected cluster,
# and each demo camera sees the target's whole bounding box.
# Session 7: the branch rests in the middle of the handle's hole, not in the mug's wall; and no demo shares its
# layout with an evaluated trial (make-demos --layout-offset, default 10^6).
# Augmentation: the tool's and the target's frames turn about z independently (rotation yaw, target_rotation
# yaw). That is exact: A is the tool's world-aligned cloud frame at the start, so turning it turns the mug's
# starting yaw, and the same body motion ends in the same hang on the tree (X_BA' = Y_B^-1 X_BA Y_A). Turned
# together ("shared", until session 8), the 112 demos hold only 112 relative yaws of mug and tree. Measured
# (benchmarks/bench_hang_prior, S1, S2, OOD, seeds 100-102): steering's choice threads a branch in 6 of 9
# against 4 of 9 with shared turns, 0.71 of all final particles against 0.44. Its unsteered samples spread
# over the branches where the shared-turn prior's piled onto one wrong place; steering picks among them.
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
augment: {rotation: yaw, target_rotation: yaw, yaw_range_deg: 180.0, translation_std: 0.0}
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
