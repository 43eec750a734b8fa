# Variant D (paper Table V): the full LFP (CLM priors, CQF weighting alpha = 1 - W_lane, beta = W_lane, LFE).
model:
  net:
    init_args:
      image_branch:
        init_args:
          lane_prior: null
      fusion:
        class_path: lfp_lightning.model.LFPFusion
