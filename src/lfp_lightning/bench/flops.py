"""FLOPs per module and achieved GFLOP/s against a same-run dense matmul.

``torch.utils.flop_counter.FlopCounterMode`` counts the FLOPs of matrix
products, convolutions and attention (2 per multiply-add). The net runs in
``eval`` mode with autograd *enabled* for the count: under
``no_grad``/``inference_mode`` PyTorch's fused transformer fast path hides
its matmuls from the counter. CPU attention (``aten._scaled_dot_product_
flash_attention_for_cpu``) is not in the counter's registry, so it is added
with the counter's own ``sdpa_flop_count``. Pillarisation, lane sampling and
the CQF are gathers, scatters and element-wise arithmetic: the counter
gives them 0 FLOPs (their time is in the latency breakdown).

Achieved throughput is counted FLOPs over the median eager forward time
(batch 1, inference mode), interleaved with a dense ``n x n`` matmul whose
``2 n^3`` FLOPs are about the forward's (``n`` clamped to a range that runs
in reasonable time), in the same dtype as the forward (float32 on the CPU,
bf16 under autocast on a GPU).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

from lfp_lightning.bench.inputs import make_sensors, named_configs
from lfp_lightning.bench.latency import autocast_for, build_eval_nets
from lfp_lightning.bench.timing import interleaved_samples, summarize
from lfp_lightning.variants import VARIANTS

__all__ = ["beyond", "count_module_flops", "run_flops"]


def _cpu_flash_attention_flops(query_shape: Any, key_shape: Any, value_shape: Any, *args: Any, **kwargs: Any) -> int:
    return int(sdpa_flop_count(query_shape, key_shape, value_shape))


def _custom_mapping() -> dict[Any, Any]:
    op = getattr(torch.ops.aten, "_scaled_dot_product_flash_attention_for_cpu", None)
    return {op: _cpu_flash_attention_flops} if op is not None else {}


def count_module_flops(net: torch.nn.Module, sensors: Any) -> dict[str, int]:
    """FLOPs per module name (``LFPNet.image_branch...``; ``Global`` is the whole forward)."""
    counter = FlopCounterMode(display=False, custom_mapping=_custom_mapping())
    with torch.enable_grad(), counter:
        net(sensors)
    return {name: int(sum(ops.values())) for name, ops in counter.get_flop_counts().items()}


def _sections(counts: dict[str, int]) -> dict[str, int]:
    def get(name: str) -> int:
        return counts.get(f"LFPNet.{name}", 0)

    lfe = sum(get(f"lidar_branch.{m}") for m in ("pillar_encoder", "query_projection", "memory_projection"))
    return {
        "backbone": get("image_branch.backbone"),
        "clm": get("image_branch") - get("image_branch.backbone"),
        "pillarisation": 0,
        "sampling": 0,
        "lfe_encoder": lfe,
        # the eval path (transformer_inference) calls no block.forward: its products count under the fusion, whose
        # forward runs the LiDAR branch (encoder and block; the CQF's own arithmetic counts 0)
        "lfe_lidar_block": get("fusion") - lfe,
        "cqf": 0,
        "heads": get("heads"),
        "total": counts.get("Global", 0),
    }


def beyond(base: Mapping[str, Any], more: Mapping[str, Any]) -> dict[str, float | None]:
    """The FLOPs and time that ``more`` (a variant's entry: ``gflops``, ``forward_ms``) adds to ``base``, and
    their rate: ``gflop``, ``ms`` and ``gflop_per_s`` (None when ``more`` was not slower).

    The time ratio ``more / base`` stays under the FLOPs ratio only when the added FLOPs run at least as fast
    as ``base``'s own (``base["achieved_gflop_per_s"]``).
    """
    gflop = float(more["gflops"]["total"] - base["gflops"]["total"])
    ms = float(more["forward_ms"] - base["forward_ms"])
    return {"gflop": gflop, "ms": ms, "gflop_per_s": gflop / (ms / 1000) if ms > 0 else None}


def _matmul_size(flops: float, device: torch.device) -> int:
    n = round((flops / 2) ** (1 / 3))
    low, high = (256, 2048) if device.type == "cpu" else (1024, 8192)
    return int(min(max(n, low), high))


def run_flops(
    configs: Sequence[str] | Mapping[str, Any],
    scan: NDArray[np.float32],
    device: str | torch.device = "cpu",
    variants: Sequence[str] | None = None,
    warmup: int = 1,
    repeats: int = 5,
    bf16: bool = True,
) -> dict[str, Any]:
    """GFLOPs per section and variant (default: every registered one), achieved GFLOP/s and the matmul reference;
    JSON-ready."""
    device = torch.device(device)
    variants = list(VARIANTS) if variants is None else list(variants)
    out: dict[str, Any] = {
        "settings": {
            "device": str(device),
            "counter": "torch.utils.flop_counter.FlopCounterMode (+ CPU flash attention via sdpa_flop_count)",
            "not_counted": "pillarisation, sampling, CQF (gather/scatter/element-wise): 0 by construction",
            "precision": "bf16-autocast" if (device.type == "cuda" and bf16) else "float32",
            "repeats": repeats,
        },
        "configs": {},
    }
    for config, c in named_configs(configs):
        sensors = make_sensors(c, 1, scan, device=str(device))
        nets = build_eval_nets(c, variants, device)
        entry: dict[str, Any] = {"variants": {}}
        for variant, net in nets.items():
            sections = _sections(count_module_flops(net, sensors))
            entry["variants"][variant] = {"gflops": {k: v / 1e9 for k, v in sections.items()}}
        total = max(entry["variants"][v]["gflops"]["total"] for v in nets) * 1e9
        n = _matmul_size(total, device)
        dtype = torch.bfloat16 if (device.type == "cuda" and bf16) else torch.float32
        a = torch.randn(n, n, device=device, dtype=dtype)
        b = torch.randn(n, n, device=device, dtype=dtype)

        def matmul(a: torch.Tensor = a, b: torch.Tensor = b) -> Any:
            return a @ b

        fns: dict[str, Any] = {"matmul": matmul}
        for variant, net in nets.items():

            def forward(net: torch.nn.Module = net, sensors: Any = sensors) -> Any:
                with torch.inference_mode(), autocast_for(device, bf16):
                    return net(sensors)

            fns[variant] = forward
        samples = interleaved_samples(fns, device, warmup=warmup, repeats=repeats)
        matmul_ms = float(summarize(samples["matmul"])["median"])
        matmul_gflops_s = 2 * n**3 / (matmul_ms / 1000) / 1e9
        entry["matmul"] = {"n": n, "gflop": 2 * n**3 / 1e9, "ms": matmul_ms, "gflop_per_s": matmul_gflops_s}
        for variant in nets:
            ms = float(summarize(samples[variant])["median"])
            achieved = entry["variants"][variant]["gflops"]["total"] / (ms / 1000)
            entry["variants"][variant].update(
                forward_ms=ms, achieved_gflop_per_s=achieved, share_of_matmul_rate=achieved / matmul_gflops_s
            )
        if "C" in nets and "D" in nets:
            entry["d_beyond_c"] = beyond(entry["variants"]["C"], entry["variants"]["D"])
        out["configs"][config] = entry
        del nets
    return out
