"""The GPU scripts say so, and run nothing, where there is no CUDA device; the GPU smoke profile is the paper's."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch
from sweeps.profiles import get_profile

from paths import ROOT


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present: the scripts would run")
@pytest.mark.parametrize("script", ["gpu_bench.sh", "gpu_ablation_smoke.sh"])
def test_a_gpu_script_without_a_gpu_says_so_and_exits_3(script: str, tmp_path) -> None:
    env = {"PATH": "/usr/bin:/bin", "PYTHON": sys.executable, "OUT": str(tmp_path / "out")}
    done = subprocess.run(["bash", str(ROOT / "scripts" / script)], env=env, capture_output=True, text=True)
    assert done.returncode == 3, done.stderr
    assert f"{script}: no CUDA device for {sys.executable}" in done.stderr and "nothing was run" in done.stderr
    assert not (tmp_path / "out").exists()


def test_the_gpu_smoke_profile_is_the_full_profile_on_a_few_batches() -> None:
    full, smoke = get_profile("full"), get_profile("full_smoke")
    assert (smoke.model, smoke.precision, smoke.lr, smoke.point_reduction) == ("paper", "bf16-mixed", full.lr, "sum")
    assert smoke.trainer_kwargs()["limit_train_batches"] == 20 and smoke.max_epochs == 1
    sizes = {k: smoke.generate[k] for k in ("width", "height", "n_lanes", "n_points")}
    assert sizes == {k: full.generate[k] for k in sizes}
