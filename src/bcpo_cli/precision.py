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
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

MATMUL = {"fp32": "highest", "medium": "medium"}
"""``torch.set_float32_matmul_precision`` per mode."""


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
