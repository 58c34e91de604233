"""What one step consumes, as fourd's `Clip` (core/src/engine/clip.rs)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import torch


@dataclass
class Scan:
    points: torch.Tensor  # [N, 4] f32: x, y, z, intensity (sensor frame)
    pose: torch.Tensor  # [4, 4] f64 sensor-to-world, rigid
    time: float  # seconds


@dataclass
class Camera:
    intrinsic: torch.Tensor  # [3, 3] f32, pixels of this image
    lidar_to_camera: torch.Tensor  # [4, 4] f32, current sensor frame -> camera
    width: int
    height: int
    rgb: Optional[torch.Tensor] = None  # [H, W, 3] uint8 at the config's image size
    i4: Optional[torch.Tensor] = None  # precomputed maps, [ceil(H/4), ceil(W/4), D] f32
    i8: Optional[torch.Tensor] = None  # [ceil(H/8), ceil(W/8), D] f32


@dataclass
class Clip:
    current: Scan
    previous: Optional[Scan] = None
    cameras: list[Camera] = field(default_factory=list)


@dataclass
class StepOutput:
    """Per input point of both scans (scan t first)."""

    cls: torch.Tensor  # [N_t + N_t-1] int64, -1 = void / dropped
    track_id: torch.Tensor  # [N] int64, 0 for stuff and void
    confidence: torch.Tensor  # [N] f32
    # [N] bool: the point's best two query products are within 1e-5
    # (relative): its query, so class and id, is not decided at f32 precision.
    near_tie: Optional[torch.Tensor] = None
