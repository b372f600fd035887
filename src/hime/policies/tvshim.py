"""Let PyPI's CUDA-linked torchvision import beside the CPU torch wheel (lerobot needs torchvision).

torchvision 0.28.0 from PyPI is built against CUDA torch; next to `torch 2.13.0+cpu` its compiled
ops do not load and `import torchvision` dies in `_meta_registrations` with "operator
torchvision::nms does not exist". Defining the two op schemas it registers fake kernels for lets
the pure-Python parts (models, transforms, FrozenBatchNorm2d: all lerobot uses) import; compiled ops
such as `torchvision.ops.nms` still raise. When the builds match, `install()` is a plain import.
See /work/shared/research/lerobot-on-py311.md §3 (docs/policies.md for users).
"""

from __future__ import annotations

import sys

_LIB = None  # keep a reference: a collected Library deregisters its definitions


def install() -> None:
    """Import torchvision, defining the missing op schemas first if the build needs them."""
    global _LIB
    if _LIB is not None or "torchvision" in sys.modules:
        return
    import torch

    try:
        import torchvision
        return
    except RuntimeError as e:
        if "torchvision::nms" not in str(e):
            raise
    for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
        del sys.modules[name]
    _LIB = torch.library.Library("torchvision", "DEF")
    _LIB.define("nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    _LIB.define("qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
    import torchvision  # noqa: F401


install()
