# The `cpu` recipe, third version (v3, docs/training_cpu.md "v3"): the v2 recipe (configs/cpu.yaml) plus
#   * the signal from the narrow signal camera (SignalCameraHead; data from `lfp generate --signal-camera`):
#     a far-side lamp is 2-3 px there, under a pixel in the 64x128 views;
#   * the plan loss weighs the stations nearest the ego most (EgoDistanceWeight, 1 within 10 m) instead of
#     the paper's 1 / distance-to-target-point, which weighs them least;
#   * occupancy's focal loss weighs occupied stations 0.9 (about 5 % of stations; at 0.25 it never fires);
#   * the signal cross-entropy weighted by inverse class frequency of the training labels (yellow 3.6 %);
#   * speed and plan weighed up (theta 3, zeta 16, the plan's focal rho 1): at the v2 checkpoint the plan term
#     had 0.1 % of the backbone's gradient and speed 18 % against the point terms' 77 %; with these weights
#     plan 12 %, speed 29 %, points 49 % (scripts/loss_gradient_shares.py, results/cpu3/gradient_shares.md).
# Data and command:
#   RECIPE=v3 scripts/train_cpu.sh
#   lfp fit --config configs/cpu_v3.yaml --data.data_dir DATA [--ckpt_path last]
seed_everything: 0
trainer:
  accelerator: cpu
  devices: 1
  max_epochs: 10
  log_every_n_steps: 50
  deterministic: true
  gradient_clip_val: 1.0
  limit_val_batches: 40
  num_sanity_val_steps: 0
  default_root_dir: runs/cpu3
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/cpu3
      name: logs
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: runs/cpu3/checkpoints
        filename: "epoch{epoch:02d}"
        auto_insert_metric_name: false
        save_top_k: -1
        save_last: true
        every_n_epochs: 1
    - class_path: lfp_lightning.callbacks.WallClockCallback
model:
  lr: 0.001
  weight_decay: 0.01
  warmup_steps: 200
  min_lr_ratio: 0.02
  train_metrics_every_n_steps: 50
  net:
    class_path: lfp_lightning.model.LFPNet
    init_args:
      image_branch:
        class_path: lfp_lightning.model.ImageBranch
        init_args:
          backbone: resnet18
          backbone_stages: 3
          num_views: 4
          embed_dim: 64
          num_lanes: 8
          points_per_lane: 20
          num_layers: 1
          num_heads: 4
          dropout: 0.0
          lane_prior:
            class_path: lfp_lightning.model.CLMLanePrior
            init_args:
              embed_dim: 64
              num_views: 4
              num_lanes: 8
              points_per_lane: 20
              pool_size: [2, 4]
          condition:
            class_path: lfp_lightning.model.TargetPointCondition
            init_args:
              embed_dim: 64
      lidar_branch:
        class_path: lfp_lightning.model.LidarBranch
        init_args:
          embed_dim: 64
          num_layers: 1
          num_heads: 4
          pillar_channels: 32
          max_points_per_pillar: 16
          pillar_size: [0.5, 0.5, 8.0]
      fusion:
        class_path: lfp_lightning.model.LFPFusion
      heads:
        class_path: lfp_lightning.model.LFPHeads
        init_args:
          embed_dim: 64
          num_lanes: 8
          points_per_lane: 20
      signal_head:
        class_path: lfp_lightning.model.SignalCameraHead
        init_args:
          backbone: resnet18
          backbone_stages: 2
          pool: [4, 4]
          hidden: 128
  loss:
    class_path: lfp_lightning.training.loss.LFPLoss
    init_args:
      point_reduction: mean
      iota: 1.0
      theta: 3.0
      zeta: 16.0
      rho: 1.0
      occupancy_alpha: 0.9
      signal_class_weights: [0.436, 1.709, 7.004, 1.024]
      plan_weight:
        class_path: lfp_lightning.training.loss.EgoDistanceWeight
        init_args:
          near_m: 10.0
      matcher:
        class_path: lfp_lightning.training.matching.SlotOrderMatcher
data:
  class_path: lfp_lightning.data.LFPDataModule
  init_args:
    data_dir: runs/cpu3/data/train
    batch_size: 8
    num_workers: 0
