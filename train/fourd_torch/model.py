"""The whole 4D-Former step as fourd runs it, in PyTorch.

``FourDFormer(cfg)`` holds ``image`` (ResNet + FPN), ``lidar`` (SPVCNN-style
backbone with point-level image fusion), ``decoder`` (panoptic decoder) and
``tam`` (the tracklet association MLP); its ``state_dict`` names are fourd's
tensor names (docs/tensors.md) up to layouts and optional ``.bn`` groups
(``weights.to_fourd`` / ``weights.from_fourd``). ``step(clip)`` runs one clip
in fourd's order and returns per input point class, track id and confidence;
the tracker state lives in the model (``reset()`` starts a sequence).
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from .clip import Clip, StepOutput
from .config import Config
from .decoder import PanopticDecoder
from .image import ImageEncoder
from .lidar import LidarBackbone
from .panoptic import VOID, near_tie_points, panoptic_points, panoptic_queries, point_instances, scatter_to_inputs
from .points import prepare_points
from .record import NO_RECORD, Recorder
from .tam import TAM
from .track import Tracker


class FourDFormer(nn.Module):
    def __init__(self, cfg: Config, bn: bool = False):
        super().__init__()
        self.cfg = cfg
        self.image = ImageEncoder(cfg, bn=bn)
        self.lidar = LidarBackbone(cfg, bn=bn)
        self.decoder = PanopticDecoder(cfg)
        self.tam = TAM(cfg)
        self.tracker = Tracker(cfg)

    def reset(self) -> None:
        """A new sequence: empties the track bank, ids restart at 1."""
        self.tracker.reset()

    @torch.no_grad()
    def step(
        self, clip: Clip, rec: Recorder = NO_RECORD, score_threshold: Optional[float] = None
    ) -> StepOutput:
        """One clip (scan t, optional scan t-1, cameras of frame t).

        Outputs are per input point of both scans, scan t first: class
        (-1 = void or dropped), track id (0 for stuff and void), confidence.
        """
        cfg = self.cfg
        thr = cfg.score_threshold if score_threshold is None else score_threshold
        maps = []
        for cam in clip.cameras:
            if cam.rgb is not None:
                maps.append(self.image(cam.rgb, rec))
            else:
                maps.append((cam.i4, cam.i8))
        prep = prepare_points(clip, cfg)
        lid = self.lidar(prep.features, None, [m[0] for m in maps], clip.cameras, rec)
        dec = self.decoder(lid, maps, clip.cameras, rec)
        qi = panoptic_queries(dec.class_logits, thr)
        pi = panoptic_points(dec.mask_logits, qi)

        n_cur_in = clip.current.points.shape[0]
        n_prev_in = clip.previous.points.shape[0] if clip.previous is not None else 0
        total = n_cur_in + n_prev_in
        on_cur = prep.scan == 0
        n_current = int(on_cur.sum())
        prev_index = None
        if clip.previous is not None:
            prev_index = prep.src[~on_cur] - n_cur_in
        ts = self.tracker.step(
            self.tam,
            dec.queries,
            qi.query_class,
            pi.point_query,
            n_current,
            prep.world,
            prev_index,
            n_prev_in if clip.previous is not None else None,
            rec,
        )
        inst = point_instances(pi.point_query, qi.query_class, ts.query_track_id, cfg.num_things)
        self.tracker.remember(inst[:n_current], n_cur_in, prep.src[:n_current])
        return StepOutput(
            cls=scatter_to_inputs(pi.point_class, prep.src, total, VOID),
            track_id=scatter_to_inputs(inst, prep.src, total, 0),
            confidence=scatter_to_inputs(pi.confidence, prep.src, total, 0.0),
            near_tie=scatter_to_inputs(near_tie_points(pi.products), prep.src, total, False),
        )
