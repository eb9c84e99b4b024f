"""Deterministic torch, below both the training package and the learned controllers."""

from __future__ import annotations


def deterministic_torch(torch_threads: int = 1) -> None:
    """Fixed thread count and deterministic kernels: a float reduction split over a varying
    number of threads changes the last bits of a policy's output between runs."""
    import torch

    torch.set_num_threads(int(torch_threads))
    torch.use_deterministic_algorithms(True)
