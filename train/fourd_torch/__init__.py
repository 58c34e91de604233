"""fourd_torch: a PyTorch 4D-Former written independently of fourd.

It implements the network fourd-core runs (paper, ../shared/DESIGN.md,
fourd's docs/), with module names equal to fourd's tensor names, so that a
model trained here exports to fourd's safetensors and fourd's f32 path can be
checked layer by layer against it.
"""

import torch

torch.set_num_threads(2)
