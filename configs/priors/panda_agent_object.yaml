# The shipped agent-object (grasp) prior of the Panda hand: models/priors/panda_agent_object/.
# Data: grasps verified in Drake simulation, approached with the fingers fully open as the app's Executor
# approaches (--approach-open full; session 6), made by
#   h2a gen-grasps --hand panda --objects cup,cup_tall,cup_handle,mug,bowl,bowl_wide,cookie_box --n 160 --approach-open full --out data/dro_panda_v4 --jobs 2 --augment 8
#   h2a grasp-dataset data/dro_panda_v4 --out data/priors/panda_grasps_v4
# (973 candidates simulated in 225 s on 2 cores; 715 verified: cup 111, cup_tall 137, cup_handle 120, mug 105,
# bowl 81, bowl_wide 14, cookie_box 147. OOD-only objects such as bowl_deep are left out.)
# The objects are drawn equally often (train.balance_groups) for 16000 steps (10.7 min on 2 cores). Before
# session 6 the data were verified at contact width + 2 cm (--n 40, the bowl 18 grasps): 62% of the cup grasps
# were rim pinches that the fully open hand cannot reach, and the bowl's ring of rim pinches was not learnt
# (samples 2.4-10.8 cm from its axis against 7.6-8.1 in the data). See models/priors/README.md.
data: data/priors/panda_grasps_v4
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
  steps: 16000
  lr: 1.0e-3
  lr_warmup_steps: 100
  ema_decay: 0.999
  checkpoint_every: 1000
  eval_every: 250
  seed: 0
  device: auto
  num_threads: 1
  balance_groups: true
