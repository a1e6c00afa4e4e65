# Object-object prior, the paper's GPU settings (appendix "Model and Training Details"): point-transformer
# condition encoder with feature dimension 256, DP3-style U-Net, batch 512, 60k steps, Adam lr 1e-4,
# 100 training / 20 sampling steps. The U-Net stays compact so that steering meets its CPU speed target.
data: data/priors/synthetic_oo
out: runs/priors/object_object_gpu
prior:
  kind: object_object
  horizon: 16
  num_points: 256
  point_scale: 0.1
  encoder: {kind: point_transformer, feature_dim: 256, num_centers: 32, knn: 16, width: 128, depth: 2, heads: 4}
  unet: {down_dims: [32, 64], kernel_size: 5, n_groups: 8, time_embed_dim: 64, blocks_per_level: 1}
  diffusion: {num_train_steps: 100, num_inference_steps: 20, schedule: squaredcos_cap_v2, sampler: ddpm, clip_x0: 4.0}
augment: {rotation: yaw, target_rotation: shared, yaw_range_deg: 180.0, translation_std: 0.0}
train:
  batch_size: 512
  steps: 60000
  lr: 1.0e-4
  weight_decay: 0.0
  lr_warmup_steps: 500
  lr_cosine: false
  ema_decay: 0.9995
  checkpoint_every: 5000
  eval_every: 1000
  seed: 0
  device: cuda
