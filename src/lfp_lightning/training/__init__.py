"""Training: ``module`` (``LFPModule``, the LightningModule), ``loss`` (``LFPLoss``) and ``loss_weights``,
``matching`` (predicted lanes to labels), and ``baseline`` (``ConstantPrior``: the constant per-slot prior fitted
on the training labels, the floor a trained network must beat; ``lfp baseline``)."""
