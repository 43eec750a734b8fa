"""The paper's loss weights (Sec. III-F): one home for ``LFPLoss``'s defaults and the loss-weight sweeps.

``gamma:delta:epsilon:varepsilon:zeta:eta:theta:iota = 3:2:1:3:4:5:1:0.1`` weigh the ROI, intersection,
direction, occupancy, plan, edge, speed and signal terms. Kept apart from ``loss`` so that sweep tools read
them without importing torch.
"""

from __future__ import annotations

__all__ = ["PAPER_LOSS_WEIGHTS"]

PAPER_LOSS_WEIGHTS: dict[str, float] = {
    "gamma": 3.0,
    "delta": 2.0,
    "epsilon": 1.0,
    "varepsilon": 3.0,
    "zeta": 4.0,
    "eta": 5.0,
    "theta": 1.0,
    "iota": 0.1,
}
