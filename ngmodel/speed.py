"""CPU speed helpers for training: a cheap dropout and glibc allocator settings.

Profiling the ``paper`` decoder on this machine (``bench/train.py``) showed that the matrix
multiplies took under a fifth of a training step; the rest went to element-wise work, and two
costs dominated it:

- ``torch.nn.Dropout`` draws one Mersenne-Twister number per activation (``bernoulli_``): about
  13x the time of the layer's matmul for a 32,768 x 512 bf16 activation. :class:`FastDropout`
  takes 8 mask bytes per 64-bit draw of numpy's SFC64 generator instead (about 50x cheaper);
  its seed comes from torch's global generator, so ``torch.manual_seed`` and a checkpoint's RNG
  state still fix every mask.
- glibc serves each activation-sized buffer (> 32 MiB) with a fresh ``mmap`` and returns it on
  free, so every op on such a tensor page-faults its output in again. :func:`tune_allocator`
  keeps freed memory in the heap for reuse.
"""

from __future__ import annotations

import ctypes
import logging
import sys

import numpy as np
import torch
from torch import nn

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_MAX = -1, -2, -4
_tuned = False


def native_bf16(device_type: str = "cpu") -> bool:
    """Whether this device multiplies bf16 matrices natively: a CUDA GPU that supports bf16, or a CPU
    with AMX tiles or AVX512-BF16. Elsewhere PyTorch emulates bf16 on the CPU, far slower than fp32:
    a 2048 x 512 by 512 x 512 matmul took 48x its fp32 time on an AVX2-only machine (one thread),
    where AMX makes it about 10x faster than fp32."""
    if device_type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    cpu = torch.cpu
    probes = [getattr(cpu, name, None) for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported")]
    return any(bool(probe()) for probe in probes if probe is not None)


def bf16_on(flag: bool | None, device_type: str = "cpu") -> bool:
    """A ``bf16`` setting resolved: True / False as given, None (the default): :func:`native_bf16`."""
    return native_bf16(device_type) if flag is None else bool(flag)


def autocast_bf16(flag: bool | None, device_type: str = "cpu"):
    """``torch.autocast`` to bf16 on ``device_type`` ("cpu" or "cuda") where :func:`bf16_on` says so."""
    return torch.autocast("cpu" if device_type == "cpu" else "cuda", dtype=torch.bfloat16,
                          enabled=bf16_on(flag, device_type))


def resolve_precision(precision: str, accelerator: str = "cpu") -> str:
    """Lightning's ``precision`` for ``trainer.precision``: "auto" is "bf16-mixed" where the device
    computes bf16 natively (:func:`native_bf16`) and "32-true" elsewhere; other values as given."""
    if precision != "auto":
        return precision
    device = "cuda" if accelerator in ("gpu", "cuda") else "cpu"
    return "bf16-mixed" if native_bf16(device) else "32-true"


def to_device(t: torch.Tensor, device: torch.device) -> torch.Tensor:
    """``t`` (a small CPU tensor) on ``device`` without making the host wait: to a CUDA device through
    pinned memory and a non-blocking copy (a plain copy from pageable memory waits for the GPU's
    queued work to finish), elsewhere a plain ``.to``."""
    if device.type == "cuda" and t.device.type == "cpu":
        return t.pin_memory().to(device, non_blocking=True)
    return t.to(device)


def tune_allocator() -> bool:
    """Keep large freed buffers in the process heap (glibc ``mallopt``); True if applied.

    Sets ``M_MMAP_MAX = 0`` (no per-allocation ``mmap``), ``M_TRIM_THRESHOLD = 1 GiB`` and
    ``M_TOP_PAD = 64 MiB``. A no-op on other C libraries. Affects the whole process; call it once,
    before training starts.
    """
    global _tuned
    if _tuned:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = all(libc.mallopt(k, v) == 1 for k, v in
                 ((_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, 1 << 30), (_M_TOP_PAD, 64 << 20)))
    except (OSError, AttributeError):
        return False
    _tuned = ok
    log.debug("glibc allocator tuned for large tensors: %s", ok)
    return ok


def dropout_mask(shape: torch.Size | tuple[int, ...], p: float, dtype: torch.dtype) -> torch.Tensor:
    """A dropout mask of ``shape``: 0 with probability ``p`` (quantised to k/256), else 1/(1-p).

    Seeded from torch's global generator (one 63-bit draw per call).
    """
    n = int(np.prod(shape))
    drop = round(p * 256)
    seed = int(torch.randint(0, 2**62, ()).item())
    raw = np.random.SFC64(seed).random_raw((n + 7) // 8)
    u8 = torch.from_numpy(raw.view(np.uint8)[:n]).view(shape)
    scale = 256.0 / (256 - drop)
    return (u8 >= drop).to(dtype).mul_(scale)


class FastDropout(nn.Module):
    """Inverted dropout with mask bytes from numpy's SFC64 (see the module docstring).

    ``p`` is rounded to a multiple of 1/256 (0.2 -> 51/256 = 0.199); kept activations are scaled by
    ``256 / (256 - 256 p)``, so the expected activation is unchanged. Identity in eval mode.
    The numpy masks are the faster path only for CPU tensors; on any other device (a GPU draws its
    own masks in one fused kernel) it is ``torch.nn.functional.dropout`` with the same ``p``.
    """

    def __init__(self, p: float):
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout p={p}: must be in [0, 1)")
        self.p = p

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or round(self.p * 256) == 0:
            return x
        if x.device.type != "cpu":
            return nn.functional.dropout(x, self.p, training=True)
        return x * dropout_mask(x.shape, self.p, x.dtype)

    def extra_repr(self) -> str:
        return f"p={self.p} (quantised to {round(self.p * 256)}/256)"
