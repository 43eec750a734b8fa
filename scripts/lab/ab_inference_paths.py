"""A/B of two CPU inference choices on the paper config, C and D interleaved (batch 1, one thread, float32).

    python scripts/lab/ab_inference_paths.py attention --rounds 12   # oneDNN attention against PyTorch's kernel
    python scripts/lab/ab_inference_paths.py attention --malloc-defaults   # the same with glibc's malloc as is
    python scripts/lab/ab_inference_paths.py softmax --rounds 12     # oneDNN attention: unshifted 2**s against softmax
    python scripts/lab/ab_inference_paths.py allocator --rounds 8    # freed memory kept against glibc's defaults

``attention`` times both kernels in one process, round by round (``model.attention``'s eligibility test
switched off for "pytorch"), with freed memory kept as the ``lfp`` command keeps it unless
``--malloc-defaults``. ``softmax`` does the same for the oneDNN path's two softmax variants (the unshifted
base-2 exponentials, or the shifted in-place softmax for every call: ``model.attention._unshifted_attention``
switched off for "shifted"). ``allocator`` runs the same timing twice in child processes, one with
``keep_freed_memory()`` and one without, one after the other, and counts page faults a forward. Prints one
JSON object per setting: median ms of C and D, D - C, the paired median of D/C with its IQR, faults.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

import torch


def _faults() -> int:
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt


def _forwards() -> dict[str, Callable[[], object]]:
    from lfp_lightning.bench.inputs import make_sensors, named_configs
    from lfp_lightning.bench.latency import _forward_fn, build_eval_nets
    from lfp_lightning.bench.scans import simtown_static_scans

    scan = simtown_static_scans("town_grid", 1, seed=1)[0].points
    ((_, config),) = named_configs(["paper"])
    sensors = make_sensors(config, 1, scan, seed=0)
    cpu = torch.device("cpu")
    return {v: _forward_fn(net, sensors, cpu, False) for v, net in build_eval_nets(config, ["C", "D"], cpu).items()}


def _summary(setting: str, ms: dict[str, list[float]], faults: dict[str, list[int]]) -> dict[str, object]:
    ratios = sorted(d / c for c, d in zip(ms["C"], ms["D"], strict=True))
    q = len(ratios) // 4
    return {
        "setting": setting,
        "rounds": len(ratios),
        "c_ms": round(statistics.median(ms["C"]), 1),
        "d_ms": round(statistics.median(ms["D"]), 1),
        "d_minus_c_ms": round(statistics.median(ms["D"]) - statistics.median(ms["C"]), 1),
        "d_over_c_paired": round(statistics.median(ratios), 4),
        "d_over_c_iqr": [round(ratios[q], 4), round(ratios[-1 - q], 4)],
        "faults_per_forward": {v: int(statistics.median(f)) for v, f in faults.items()},
    }


def _time(rounds: int, settings: dict[str, Callable[[], None]]) -> list[dict[str, object]]:
    """Rounds of C and D under each setting (orders alternate), one warm-up round first."""
    forwards = _forwards()
    ms: dict[str, dict[str, list[float]]] = {s: {"C": [], "D": []} for s in settings}
    faults: dict[str, dict[str, list[int]]] = {s: {"C": [], "D": []} for s in settings}
    for r in range(rounds + 1):
        for setting in list(settings) if r % 2 == 0 else list(settings)[::-1]:
            settings[setting]()
            for variant in ("D", "C") if r % 2 == 0 else ("C", "D"):
                before, start = _faults(), time.perf_counter()
                forwards[variant]()
                elapsed = 1e3 * (time.perf_counter() - start)
                if r:
                    ms[setting][variant].append(elapsed)
                    faults[setting][variant].append(_faults() - before)
    return [_summary(s, ms[s], faults[s]) for s in settings]


def _switchable(rounds: int, malloc_defaults: bool, name: str, off: object, settings: tuple[str, str]) -> None:
    """Time ``accel.attention.<name>`` replaced by ``off`` (setting ``settings[0]``) against it as is, with the
    opt-in kernels on (``lfp_lightning.accel``)."""
    from lfp_lightning import accel
    from lfp_lightning.accel import attention
    from lfp_lightning.accel.malloc import allocator_setting

    accel.enable(malloc=not malloc_defaults)
    original = getattr(attention, name)

    def use(replacement: object) -> Callable[[], None]:
        return lambda: setattr(attention, name, replacement)

    for row in _time(rounds, {settings[0]: use(off), settings[1]: use(original)}):
        print(json.dumps({**row, "malloc": allocator_setting()}))


def _attention(rounds: int, malloc_defaults: bool) -> None:
    _switchable(rounds, malloc_defaults, "_onednn_eligible", lambda *args: False, ("pytorch", "onednn"))


def _softmax(rounds: int, malloc_defaults: bool) -> None:
    _switchable(rounds, malloc_defaults, "_unshifted_attention", lambda *args: None, ("shifted", "unshifted"))


def _allocator(rounds: int) -> None:
    for keep in ("0", "1"):
        env = dict(os.environ, AB_KEEP_FREED_MEMORY=keep)
        subprocess.run([sys.executable, __file__, "allocator-child", "--rounds", str(rounds)], env=env, check=True)


def _allocator_child(rounds: int) -> None:
    from lfp_lightning.accel.malloc import allocator_setting, keep_freed_memory

    if os.environ.get("AB_KEEP_FREED_MEMORY") == "1":
        keep_freed_memory()
    (row,) = _time(rounds, {allocator_setting(): lambda: None})
    row["peak_rss_gib"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2)
    print(json.dumps(row), flush=True)


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("compare", choices=("attention", "softmax", "allocator", "allocator-child"))
    parser.add_argument("--rounds", type=_positive, default=8, help="timed rounds after one warm-up round")
    parser.add_argument("--malloc-defaults", action="store_true", help="attention, softmax: leave glibc's malloc as is")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.compare in ("attention", "softmax"):
        (_attention if args.compare == "attention" else _softmax)(args.rounds, args.malloc_defaults)
    else:
        (_allocator if args.compare == "allocator" else _allocator_child)(args.rounds)


if __name__ == "__main__":
    main()
