"""``FusionWeightCallback``: the CQF fusion weights the network used, per lane slot.

CQF (paper Sec. III-D) mixes the two branches with per-lane weights:
the query is ``(1 - α) q_image + α q_lidar`` and the enhanced feature
``β f_image + (1 - β) f_lidar``. Variant D learns them (``α = 1 - W_lane``,
``β = W_lane``, ``W_lane`` predicted from the image); B fixes ``α = 1,
β = 0.5``; C uses the camera only (``α = 0, β = 1``). This callback reads the
weights the network reports in ``LFPOutput.aux`` (``fusion_alpha``,
``fusion_beta``, ``[B, N_d]``) from each validation/test step and, at the end
of each epoch, logs their means over frames: ``{split}_fusion_alpha`` and
``{split}_fusion_beta`` over all slots, and ``{split}_fusion_alpha_slot<k>``
for each slot ``k`` (slots are nearest-first). A network that reports no
weights logs nothing.
"""

from __future__ import annotations

from typing import Any

import torch

from lfp_lightning.callbacks.capture import EvalOutputsCallback, step_output

__all__ = ["FusionWeightCallback"]


class FusionWeightCallback(EvalOutputsCallback):
    """Mean fusion weights α, β over the frames of each validation (and test) epoch, overall and per slot.

    Args:
        log_test: also measure during ``trainer.test``.
    """

    def __init__(self, log_test: bool = True) -> None:
        super().__init__(log_test)
        self._sums: dict[str, torch.Tensor] = {}
        self._frames = 0

    def _record(self, outputs: Any) -> None:
        step = step_output(outputs)
        aux = step.output.aux if step is not None else {}
        if "fusion_alpha" not in aux or "fusion_beta" not in aux:
            return
        for name in ("fusion_alpha", "fusion_beta"):
            total = aux[name].detach().double().sum(dim=0).cpu()  # [N_d]
            self._sums[name] = self._sums[name] + total if name in self._sums else total
        self._frames += int(aux["fusion_alpha"].shape[0])

    def _reset(self) -> None:
        self._sums, self._frames = {}, 0

    def _values(self, split: str) -> dict[str, float]:
        if self._frames == 0:
            return {}
        alpha = self._sums["fusion_alpha"] / self._frames
        beta = self._sums["fusion_beta"] / self._frames
        values = {f"{split}_fusion_alpha": float(alpha.mean()), f"{split}_fusion_beta": float(beta.mean())}
        values.update({f"{split}_fusion_alpha_slot{k}": float(a) for k, a in enumerate(alpha)})
        return values
