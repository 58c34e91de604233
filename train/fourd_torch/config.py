"""The model description both sides agree on.

``configs/NAME.json`` is written by ``fourd config NAME --json`` (fourd's
Rust presets); a Rust test checks the committed files equal the presets, so
the two implementations cannot drift apart on a size.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

NUSCENES_CLASSES = [
    "barrier", "bicycle", "bus", "car", "construction_vehicle", "motorcycle",
    "pedestrian", "traffic_cone", "trailer", "truck", "driveable_surface",
    "other_flat", "sidewalk", "terrain", "manmade", "vegetation",
]
KITTI_CLASSES = [
    "car", "bicycle", "motorcycle", "truck", "other-vehicle", "person",
    "bicyclist", "motorcyclist", "road", "parking", "sidewalk", "other-ground",
    "building", "fence", "vegetation", "trunk", "terrain", "pole",
    "traffic-sign",
]


@dataclass(frozen=True)
class Capacities:
    max_points: int
    max_voxels: tuple[int, ...]
    max_cameras: int
    max_image: tuple[int, int]  # (width, height)
    max_projections: int
    max_tracks: int


@dataclass(frozen=True)
class Config:
    name: str
    d_model: int
    widths: tuple[int, ...]
    queries: int
    heads: int
    ffn: int
    backbone: str  # "resnet18" | "resnet50"
    image_width: int
    classes: str  # "nuscenes" | "semantickitti"
    num_classes: int
    num_things: int  # classes 0..num_things are things
    t_hist: int
    voxel_size: float
    max_range: float
    score_threshold: float
    tam_threshold: float
    capacities: Capacities

    @staticmethod
    def from_dict(d: dict) -> "Config":
        d = dict(d)
        c = d.pop("capacities")
        caps = Capacities(
            max_points=c["max_points"],
            max_voxels=tuple(c["max_voxels"]),
            max_cameras=c["max_cameras"],
            max_image=tuple(c["max_image"]),
            max_projections=c["max_projections"],
            max_tracks=c["max_tracks"],
        )
        d["widths"] = tuple(d["widths"])
        return Config(capacities=caps, **d)

    @staticmethod
    def load(name_or_path: str) -> "Config":
        """A preset by name (``tiny``, ``small``, ``embedded``, ``paper``) or a JSON file."""
        p = Path(name_or_path)
        if p.suffix == ".json" and p.exists():
            text = p.read_text()
        else:
            f = resources.files("fourd_torch") / "configs" / f"{name_or_path}.json"
            if not f.is_file():
                raise ValueError(f"unknown config {name_or_path!r}: no {f}")
            text = f.read_text()
        return Config.from_dict(json.loads(text))

    def with_classes(self, classes: str) -> "Config":
        from dataclasses import replace

        if classes == "nuscenes":
            return replace(self, classes=classes, num_classes=16, num_things=10)
        if classes == "semantickitti":
            return replace(self, classes=classes, num_classes=19, num_things=8)
        raise ValueError(f"unknown class set {classes!r}")

    @property
    def class_names(self) -> list[str]:
        return NUSCENES_CLASSES if self.classes == "nuscenes" else KITTI_CLASSES
