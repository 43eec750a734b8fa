# Ablation A (paper Table V): random lane priors instead of the CLM's (no L_roi, W_lane random).
model:
  net:
    init_args:
      image_branch:
        init_args:
          lane_prior:
            class_path: lfp_lightning.model.RandomLanePrior
            init_args:
              seed: 0
