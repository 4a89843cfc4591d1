"""A YOLOv5x-like detector: boxes around what the camera shows, with a detector's errors.

Each agent that has visible pixels is found with a confidence that falls with its size in
the image (far objects are small) and with the share of it that is hidden; its box is the tight
box of its visible pixels (what a detector sees) with jittered edges; its COCO class follows
the configured confusion (vans as trucks ...). A cyclist's or motorcyclist's rider is boxed as
a person too, as YOLO does. A few boxes land on nothing (false positives). Lines are written as
`detect.py --save-txt --save-conf` writes them: `cls cx cy w h conf`, normalised, `%g`."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cdr.classes import CLASS_NAMES, CLASS_TO_COCO
from cdr.synthetic.render import ObjectView
from cdr.synthetic.rig import choose, cumulative
from cdr.synthetic.scene import Scene

COCO_ID = {name: CLASS_TO_COCO[c] for c, name in enumerate(CLASS_NAMES)}


@dataclass(frozen=True)
class Detection:
    coco: int
    x1: float
    y1: float
    x2: float
    y2: float
    conf: float

    def line(self, width: int, height: int) -> str:
        cx, cy = (self.x1 + self.x2) / 2 / width, (self.y1 + self.y2) / 2 / height
        w, h = (self.x2 - self.x1) / width, (self.y2 - self.y1) / height
        return ("%g " * 6).rstrip() % (self.coco, cx, cy, w, h, self.conf)


def _confidence(dp, box, visible: float, rng) -> float:
    """Falls with the box's size in pixels (the square root of its area: narrow people score
    below cars of their height) and with the hidden share of the object."""
    size = math.sqrt(max((box[2] - box[0]) * (box[3] - box[1]), 1.0))
    score = (math.log(size / dp.size_50_px) / dp.size_scale
             - (1.0 - visible) / dp.hidden_scale + rng.normal(0.0, dp.score_sd))
    return dp.max_confidence / (1.0 + math.exp(-score))


def _jittered(dp, box, width: int, height: int, rng) -> tuple[float, float, float, float] | None:
    x1, y1, x2, y2 = (float(c) for c in box)
    bw, bh = x2 - x1, y2 - y1
    sx, sy = dp.jitter_frac * bw + dp.jitter_px, dp.jitter_frac * bh + dp.jitter_px
    x1, x2 = x1 + rng.normal(0, sx), x2 + rng.normal(0, sx)
    y1, y2 = y1 + rng.normal(0, sy), y2 + rng.normal(0, sy)
    x1, x2 = max(x1, 0.0), min(x2, float(width))
    y1, y2 = max(y1, 0.0), min(y2, float(height))
    if x2 - x1 < 1.0 or y2 - y1 < 1.0:
        return None
    return x1, y1, x2, y2


def detect(scene: Scene, views: list[ObjectView], p, rng: np.random.Generator
           ) -> list[Detection]:
    """Detections of one frame, highest confidence first (as YOLOv5 writes them)."""
    dp = p.detector
    W, H = scene.rig.width, scene.rig.height
    found = []
    for obj, view in zip(scene.objects, views):
        if view.visible_px == 0:
            continue
        visible = view.visible_px / max(view.silhouette_px, 1)
        confusion = dp.confusion[obj.type]
        names = list(confusion)
        coco = COCO_ID[names[choose(rng, cumulative([confusion[k] for k in names]))]]
        targets = [(coco, view.boxes.get("vehicle", view.boxes["all"]))]
        if "rider" in view.boxes and rng.random() < dp.rider_probability:
            targets.append((COCO_ID["person"], view.boxes["rider"]))
        for cls, box in targets:
            conf = _confidence(dp, box, visible, rng)
            jittered = _jittered(dp, box, W, H, rng)
            if conf >= dp.min_confidence and jittered is not None:
                found.append(Detection(cls, *jittered, conf))
    for _ in range(rng.poisson(dp.false_positives_per_frame)):
        person = rng.random() < 0.3
        h = math.exp(rng.uniform(*np.log(dp.false_positive_height_px)))
        w = h * (rng.uniform(0.3, 0.5) if person else rng.uniform(1.1, 2.2))
        x1 = rng.uniform(0, max(W - w, 1.0))
        bottom = rng.uniform(scene.rig.K[1, 2], H)
        conf = dp.min_confidence + (dp.max_confidence - dp.min_confidence) * rng.beta(1.0, 3.0)
        box = _jittered(dp, (x1, bottom - h, x1 + w, bottom), W, H, rng)
        if box is not None:
            found.append(Detection(COCO_ID["person" if person else "car"], *box, conf))
    return sorted(found, key=lambda d: -d.conf)
