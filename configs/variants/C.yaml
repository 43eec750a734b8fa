# Ablation C (paper Table V): camera only; no LiDAR branch is built and the LiDAR tensor is never read.
model:
  net:
    init_args:
      lidar_branch: null
      fusion:
        class_path: lfp_lightning.model.CameraOnlyFusion
