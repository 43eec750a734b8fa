# Ablation B (paper Table V): LiDAR query only (alpha = 1) and equal-weight feature fusion (beta = 0.5).
model:
  net:
    init_args:
      fusion:
        class_path: lfp_lightning.model.EqualFusion
