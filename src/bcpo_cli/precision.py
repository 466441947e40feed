"""A run's ``precision`` (``config.PRECISIONS``) applied in the process that trains or evaluates it.

``medium`` is torch's process-wide matmul precision: on this project's 2-core AMD EPYC (AVX512-BF16) a
one-thread float32 GEMM of 256 x 512 x 512 runs at ~95 GFLOP/s through MKL and ~205 GFLOP/s with
``set_float32_matmul_precision("medium")`` (oneDNN's bf16 kernels, float32 in and out, max abs error
1.1e-4 against float64 where plain float32 has 5e-5), and on bf16 tensors at ~410.  Each training or
evaluating process sets its run's mode at its start, so runs of several modes can share a process (the
inline executor) one after another.

Evaluation rollouts compute at float32 in every mode (``full``): oneDNN's bf16 kernels round a row
differently by batch size, and a rollout's return must not depend on how many rollouts share its batch
(``evaluation.RowInvariant``; ``tests/test_precision.py``).  The policy forward is a small part of a
rollout, whose cost is the env steps.

``medium`` only changes anything where the hardware has reduced-precision matrix units (``units``): a CPU
with AVX512-BF16 or AMX-BF16, or a GPU with TF32 (compute capability 8.0 or newer).  Elsewhere -- an
AVX2-only CPU, say, where oneDNN has no bf16 kernel -- torch computes ``medium``'s GEMMs exactly as
``fp32``'s (bitwise; ``tests/test_precision.py``), so a run labelled ``medium`` there trained at fp32.
``bcpo train`` says so before it starts, and every run records what computed its GEMMs, per stretch of
steps, in its ``gemm_history`` tag (``training.GEMM_TAG``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import torch

MATMUL = {"fp32": "highest", "medium": "medium"}
"""``torch.set_float32_matmul_precision`` per mode."""


REDUCED_UNITS = ("cpu-amx-bf16", "cpu-avx512-bf16", "cuda-tf32")
"""``units`` labels of hardware on which ``medium`` computes in reduced precision."""


def units(device: torch.device | str = "cpu") -> str:
    """What computes ``device``'s float32 GEMMs, as a short label: ``cuda-tf32`` (compute capability >= 8.0)
    or ``cuda``; on a CPU its best matrix instructions, ``cpu-amx-bf16``, ``cpu-avx512-bf16``, else torch's
    vector capability (``cpu-avx512``, ``cpu-avx2``, ...)."""
    dev = torch.device(device)
    if dev.type == "cuda":
        major, _ = torch.cuda.get_device_capability(dev)
        return "cuda-tf32" if major >= 8 else "cuda"
    flags = cpu_flags()
    if flags.get("amx_bf16"):
        return "cpu-amx-bf16"
    if flags.get("avx512_bf16"):
        return "cpu-avx512-bf16"
    return "cpu-" + torch.backends.cpu.get_cpu_capability().lower().replace(" ", "-")


def cpu_flags() -> dict:
    """The CPU's instruction-set flags as torch reads them; with an older torch, the Linux kernel's
    (``/proc/cpuinfo``, the same names: ``avx512_bf16``, ``amx_bf16``); ``{}`` where neither can say."""
    probe = getattr(torch._C._cpu, "_get_cpu_capability", None)
    if probe is not None:
        return dict(probe())
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return {}
    line = next((x for x in text.splitlines() if x.startswith("flags")), "")
    return dict.fromkeys(line.partition(":")[2].split(), True)


def takes_effect(mode: str, device: torch.device | str = "cpu") -> bool:
    """Whether ``mode`` computes differently from fp32 on ``device`` (``REDUCED_UNITS``)."""
    return mode == "fp32" or units(device) in REDUCED_UNITS


def as_fp32_note(mode: str, device: torch.device | str = "cpu") -> str:
    """What ``bcpo train`` and ``bcpo bench`` tell a user whose ``mode`` would not take effect here."""
    return f"{mode} computes exactly as fp32 here ({units(device)}: no reduced-precision matrix units)"


def apply(mode: str) -> None:
    """Set the process's float32 matmul precision for ``mode``."""
    torch.set_float32_matmul_precision(MATMUL[mode])


@contextlib.contextmanager
def full() -> Iterator[None]:
    """Float32 matrix products inside, whatever the process's mode; the mode is restored after."""
    prev = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision("highest")
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(prev)
