"""The checks to run whenever a GPU is lent (benchmarks/gpu_check.sh calls this): under 10 minutes on one GPU.

1. The tiny random-weight Qwen3-VL in bfloat16 on CUDA: shared-prefix and plain scoring give the same decisions,
   and P("1") stays within ``BF16_TOL`` of the float32 CPU reference on the same clips and instructions.
2. A 2,000-frame recipe run with ``device=cuda`` for IBRL and RLPD+BC on drawer-open (the networks end on the GPU).
3. IBRL / TD3 / RLPD state updates/s at 256 and 1024 wide on CUDA beside the CPU (benchmarks/loss_speed.py).

Without CUDA it says so and exits 0 with nothing measured. Tiny-model numbers check plumbing and precision, not
decisions that mean anything.

    bash benchmarks/gpu_check.sh            # prints Markdown tables; paste them into docs/benchmarks.md
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
BF16_TOL = 0.05  # |P_bf16("1") - P_fp32("1")|: bfloat16 keeps ~3 significant digits through ~10 layers
INSTRUCTIONS = ["Is the drawer fully open in the last frame?", "Evaluate whether the task is completed.", "x"]


def vlm_check(model_dir: Path, device: str = "cuda") -> list[str]:
    """Shared-prefix vs plain decisions in bfloat16 on ``device``, and P("1") against float32 on the CPU."""
    from torchrl_d2r.critics import VLMSuccessDetector
    from torchrl_d2r.vlm import TransformersVLM

    rng = np.random.default_rng(0)
    clips = [list(rng.integers(0, 256, (5, 96, 96, 3), dtype=np.uint8)) for _ in range(6)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = VLMSuccessDetector(TransformersVLM(model_dir, device="cpu", dtype=torch.float32, shared_prefix=False))
        plain = VLMSuccessDetector(TransformersVLM(model_dir, device=device, dtype=torch.bfloat16,
                                                   shared_prefix=False))
        fast = VLMSuccessDetector(TransformersVLM(model_dir, device=device, dtype=torch.bfloat16,
                                                  prefix_cache_size=64, vision_cache_size=64))
    worst, same = 0.0, True
    for clip in clips:
        a = ref.score_instructions(clip, INSTRUCTIONS, subsample=False)
        b = plain.score_instructions(clip, INSTRUCTIONS, subsample=False)
        c = fast.score_instructions(clip, INSTRUCTIONS, subsample=False)
        same &= b.decision.tolist() == c.decision.tolist()
        worst = max(worst, float(np.abs(b.p_success.numpy() - a.p_success.numpy()).max()),
                    float(np.abs(c.p_success.numpy() - a.p_success.numpy()).max()))
    return ["| check | result |", "|---|---|",
            f"| shared-prefix vs plain decisions on {device} bf16 "
            f"({len(clips)} clips × {len(INSTRUCTIONS)} instructions)"
            f" | {'identical' if same else 'DIFFERENT'} |",
            f"| max P(1) difference, {device} bf16 vs CPU fp32 (tolerance {BF16_TOL}) | {worst:.4f} "
            f"({'ok' if worst <= BF16_TOL else 'ABOVE TOLERANCE'}) |"]


def recipe_check(demos: Path, out: Path) -> list[str]:
    rows = ["| recipe, 2k frames, device=cuda | exit | wall |", "|---|---|---|"]
    for name, script, config in (("IBRL", "ibrl", []), ("RLPD+BC", "rlpd", ["--config-name", "config_td3_bc"])):
        cmd = [sys.executable, str(ROOT / "recipes" / script / f"{script}.py"), *config, f"demos.path={demos}",
               "env.task=metaworld/drawer-open", "collector.total_frames=2000", "eval.every_frames=1000",
               "eval.episodes=2", "device=cuda", f"logger.log_dir={out / script}", f"hydra.run.dir={out / script}/h"]
        start = time.perf_counter()
        rc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
        rows.append(f"| {name} | {rc.returncode} | {time.perf_counter() - start:.0f} s |")
        if rc.returncode:
            print(rc.stderr[-2000:], file=sys.stderr)
    return rows


def speed_check() -> list[str]:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from loss_speed import updates_per_second

    rows = ["| loss (state, batch 256) | width | CPU updates/s | CUDA updates/s | CUDA / CPU |",
            "|---|---|---|---|---|"]
    for width in (256, 1024):
        for kind in ("ibrl", "td3", "rlpd"):
            cpu = updates_per_second(kind, False, 10 if width == 1024 else 30, 256, width=width, device="cpu")
            gpu = updates_per_second(kind, False, 200, 256, width=width, device="cuda")
            rows.append(f"| {kind} | {width} | {cpu:.2f} | {gpu:.1f} | {gpu / cpu:.0f}× |")
    return rows


def main() -> int:
    if not torch.cuda.is_available():
        print(f"gpu_check: no CUDA device (torch {torch.__version__}, torch.cuda.is_available() is False): nothing "
              "measured. Run it on a machine with a GPU.")
        return 0
    from torchrl_d2r.cli import main as d2r
    from torchrl_d2r.vlm.tiny import build_tiny_qwen3_vl

    print(f"gpu_check on {torch.cuda.get_device_name(0)}, torch {torch.__version__}\n")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("\n".join(vlm_check(build_tiny_qwen3_vl(tmp / "tiny"))), "\n", flush=True)
        demos = tmp / "demos"
        assert d2r(["collect", "--task", "metaworld/drawer-open", "--episodes", "3", "--out", str(demos),
                    "--no-shadows"]) == 0
        print("\n".join(recipe_check(demos, tmp / "runs")), "\n", flush=True)
    torch.set_num_threads(1)
    print("\n".join(speed_check()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
