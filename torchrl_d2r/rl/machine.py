"""What a seeded run's numbers depend on besides the code: the CPU and the float kernels it dispatches.

A seeded run reproduces bit for bit only where torch, MKL and oneDNN pick the same kernels
(docs/experiments/reward-hacking.md, "What reproduces"). The grid runner records these facts in every cell's log,
so that a reader can tell which cells ran on which kind of machine.

Examples:
    >>> facts = machine_facts()
    >>> sorted(facts)
    ['aten_cpu_capability', 'cpu', 'cpu_family', 'cpu_model', 'kernel_pins', 'mujoco', 'torch']
    >>> facts["aten_cpu_capability"] in {"DEFAULT", "AVX2", "AVX512", "ZVECTOR", "VSX", "NO AVX"}
    True
"""
from __future__ import annotations

import os
from pathlib import Path

#: The environment variables that change which float kernels run (none is set by default).
KERNEL_PIN_VARIABLES = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "MKL_ENABLE_INSTRUCTIONS", "MKL_CBWR",
                        "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _cpuinfo() -> dict[str, str]:
    """The first processor's fields of /proc/cpuinfo (empty where the file does not exist)."""
    path = Path("/proc/cpuinfo")
    fields: dict[str, str] = {}
    if not path.is_file():
        return fields
    for line in path.read_text().splitlines():
        if not line.strip():
            break  # the first processor's block ends here
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    return fields


def machine_facts() -> dict[str, object]:
    """The CPU (model name, family, model), the kernel ISA torch dispatches, the kernel pins that are set (threads
    included), and the torch and MuJoCo versions."""
    import torch

    try:
        import mujoco
        mujoco_version = mujoco.__version__
    except ImportError:  # a machine without the simulators still records its CPU
        mujoco_version = None
    info = _cpuinfo()
    return {
        "cpu": info.get("model name", ""),
        "cpu_family": info.get("cpu family", ""),
        "cpu_model": info.get("model", ""),
        "aten_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "kernel_pins": {k: os.environ[k] for k in KERNEL_PIN_VARIABLES if k in os.environ},
        "torch": torch.__version__,
        "mujoco": mujoco_version,
    }
