# NOT SHIPPED (superseded in session 6: the shipped panda_agent_object.yaml is balanced too, on data verified
# with the hand fully open): the Panda grasp prior with its objects drawn equally often (session 4). Its sampled grasps hold
# more often by the grasp term (benchmarks.bench_grasp_prior), yet with it the steering poured in 1/4, 0/4,
# 0/4 PourInBowl trials (S1, S2, OOD) against 3/4 of four of those seeds with the shipped prior: see
# models/priors/README.md. Kept to reproduce that finding:
#   h2a train configs/priors/panda_agent_object_balanced.yaml --out <a scratch folder>
# Data: grasps verified in Drake simulation, made by
#   h2a gen-grasps --hand panda --objects cup,cup_tall,cup_handle,mug,bowl,bowl_wide,cookie_box --n 40 --out data/dro_panda_v2 --jobs 1 --augment 8
#   h2a grasp-dataset data/dro_panda_v2 --out data/priors/panda_grasps_v3
# (OOD-only objects such as bowl_deep are left out.) The dataset records each grasp's object and
# train.balance_groups draws the 7 objects equally often (the bowl has 18 verified grasps, bowl_wide 5,
# each cup 40). 16000 steps (session 4; was 8000 without balancing): the share of sampled grasps whose pads
# would hold (the grasp term's hold quality > 0.8) went from 0.02 to 0.09 on the bowl, 0.27 to 0.62 on the
# mug, 0.15 to 0.53 on the cookie box. At 2500 steps the samples had not yet separated the two grasp modes
# (rim pinch, 0.4 cm wide; whole cup from above, 6.5 cm).
data: data/priors/panda_grasps_v3
out: out/priors/panda_agent_object_balanced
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
