# Tiny LFP (variant D) for CPU: resnet18, 4 x 128x256 images, E=64, N_d=12, N_p=20, K=1.
# lfp fit --config configs/tiny.yaml [--config configs/variants/C.yaml] [--data.data_dir DATA]
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 5
  log_every_n_steps: 10
  deterministic: true
  gradient_clip_val: 1.0
model:
  lr: 0.0005
  weight_decay: 0.01
  warmup_steps: 50
  net:
    class_path: lfp_lightning.model.LFPNet
    init_args:
      image_branch:
        class_path: lfp_lightning.model.ImageBranch
        init_args:
          backbone: resnet18
          num_views: 4
          embed_dim: 64
          num_lanes: 12
          points_per_lane: 20
          num_layers: 1
          num_heads: 4
          dropout: 0.0
      lidar_branch:
        class_path: lfp_lightning.model.LidarBranch
        init_args:
          embed_dim: 64
          num_layers: 1
          num_heads: 4
          pillar_channels: 64
          max_points_per_pillar: 32
          pillar_size: [0.5, 0.5, 8.0]
      fusion:
        class_path: lfp_lightning.model.LFPFusion
      heads:
        class_path: lfp_lightning.model.LFPHeads
        init_args:
          embed_dim: 64
          num_lanes: 12
          points_per_lane: 20
  loss:
    class_path: lfp_lightning.training.loss.LFPLoss
data:
  class_path: lfp_lightning.data.LFPDataModule
  init_args:
    data_dir: data/simtown_tiny
    batch_size: 2
    num_workers: 0
