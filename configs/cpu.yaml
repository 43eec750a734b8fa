# The `cpu` recipe: LFP (variant D) that learns on a 2-core CPU in about an hour (docs/training_cpu.md).
# ResNet-18 to layer3 (stride 16), 4 x 64x128 images, E=64, N_d=8, N_p=20, K=1; lane stations every 4 m
# from each lane's point nearest the ego; half the frames from perturbed poses; GT slot j trains predicted
# slot j (SlotOrderMatcher); point L1 terms averaged; the ego speed is not an input (TargetPointCondition:
# with it the network copies the ego's standstill and never starts again in closed loop). 10 epochs of 810 steps at batch 8. Data and command:
#   scripts/train_cpu.sh            (generation + this config + test; resumable)
#   lfp fit --config configs/cpu.yaml --data.data_dir DATA [--ckpt_path last]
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
  default_root_dir: runs/cpu
  logger:
    class_path: lightning.pytorch.loggers.CSVLogger
    init_args:
      save_dir: runs/cpu
      name: logs
  callbacks:
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: runs/cpu/checkpoints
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
  loss:
    class_path: lfp_lightning.training.loss.LFPLoss
    init_args:
      point_reduction: mean
      matcher:
        class_path: lfp_lightning.training.matching.SlotOrderMatcher
data:
  class_path: lfp_lightning.data.LFPDataModule
  init_args:
    data_dir: runs/simtown_cpu/train
    batch_size: 8
    num_workers: 0
