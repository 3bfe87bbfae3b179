"""Whether training runs under bf16 autocast: only where the hardware has bf16 units."""

from __future__ import annotations

import torch

from pixviz.train.presets import TrainConfig


def use_bf16(conf: TrainConfig, device: torch.device) -> bool:
    """Whether training runs under bf16 autocast (``precision``; ``auto``: where the hardware has bf16 units)."""
    if conf.precision != "auto":
        return conf.precision == "bf16"
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return cpu_has_native_bf16()


def cpu_has_native_bf16() -> bool:
    """AVX-512 BF16 or AMX. oneDNN also runs bf16 on plain AVX-512 by emulation, which is slower than float32 (a
    forward + backward of the ``cpu`` net at batch 4 on an AVX-512 Xeon without BF16: 310 ms fp32, 730-810 ms bf16)."""
    try:
        native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
        return bool(native and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False
