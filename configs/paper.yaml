# LFP at the paper's sizes (variant D) for one GPU: resnet50, 4 x 256x512 images, E=256, N_d=30, N_p=20, K=6.
# The LFE keeps N_d x N_p = 600 lane-level pillars per frame (paper Table III).
seed_everything: 0
trainer:
  accelerator: gpu
  devices: 1
  precision: 32-true
  max_epochs: 40
  log_every_n_steps: 50
  gradient_clip_val: 1.0
model:
  lr: 0.0001
  weight_decay: 0.01
  warmup_steps: 1000
  net:
    class_path: lfp_lightning.model.LFPNet
    init_args:
      image_branch:
        class_path: lfp_lightning.model.ImageBranch
        init_args:
          backbone: resnet50
          backbone_weights: null  # a local torchvision state_dict file, e.g. resnet50 ImageNet weights
          num_views: 4
          embed_dim: 256
          num_lanes: 30
          points_per_lane: 20
          num_layers: 6
          num_heads: 8
          dropout: 0.1
      lidar_branch:
        class_path: lfp_lightning.model.LidarBranch
        init_args:
          embed_dim: 256
          num_layers: 6
          num_heads: 8
          dropout: 0.1
          pillar_channels: 64
          max_points_per_pillar: 32
          pillar_size: [0.5, 0.5, 8.0]
      fusion:
        class_path: lfp_lightning.model.LFPFusion
      heads:
        class_path: lfp_lightning.model.LFPHeads
        init_args:
          embed_dim: 256
          num_lanes: 30
          points_per_lane: 20
  loss:
    class_path: lfp_lightning.training.loss.LFPLoss
data:
  class_path: lfp_lightning.data.LFPDataModule
  init_args:
    data_dir: data/simtown
    batch_size: 8
    num_workers: 8
    pin_memory: true
