"""Same seed, other CPU kernels: 20 AdamW steps of a micro variant D on one synthetic batch, one thread.

    ATEN_CPU_CAPABILITY=avx2 python scripts/lab/isa_rounding.py      # also: default, avx512; ONEDNN_MAX_CPU_ISA=AVX2

Prints PyTorch's CPU capability, the final loss and the sum of the weights. On one machine and one setting the
numbers repeat exactly; another instruction set (``ATEN_CPU_CAPABILITY`` for PyTorch's own kernels,
``ONEDNN_MAX_CPU_ISA`` for oneDNN's convolutions) rounds differently and training goes elsewhere, which is what
a run trained again on another CPU meets.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
from lfp_lightning.training.loss import LFPLoss
from lfp_lightning.variants import build
from model_helpers import MICRO, labelled_batch


def main() -> None:
    torch.manual_seed(0)
    torch.set_num_threads(1)
    net = build("D", MICRO)
    batch = labelled_batch(MICRO, 2)
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3)
    loss = torch.zeros(())
    for _ in range(20):
        loss = LFPLoss()(net(batch.sensors), batch).total
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    weights = sum(float(p.detach().double().sum()) for p in net.parameters())
    print(f"{torch.backends.cpu.get_cpu_capability()}  loss {loss.item():.10f}  weight sum {weights:.10f}")


if __name__ == "__main__":
    main()
