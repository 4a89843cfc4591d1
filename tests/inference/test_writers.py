"""predict's picture: labels of nearby boxes stay readable."""

from __future__ import annotations

import itertools

import numpy as np

from cdr.inference.predictor import FramePrediction, ObjectDistance
from cdr.inference.writers import CLASS_COLOURS, distance_label, draw_prediction

#: six overlapping boxes of six classes around one spot of a 640 x 360 frame, as a group of
#: pedestrians and cyclists at one distance gives
BOXES = [(300, 150, 340, 250), (305, 152, 345, 252), (310, 150, 350, 250),
         (296, 155, 336, 255), (320, 151, 360, 251), (300, 149, 330, 240)]


def frame(boxes) -> FramePrediction:
    objects = [ObjectDistance(box, 10.0 + i, 1.5, cls=i) for i, box in enumerate(boxes)]
    return FramePrediction("f.png", 640, 360, 500.0, 500.0, (640, 360), objects)


def test_labels_of_overlapping_boxes_do_not_cover_each_other():
    from cdr.inference.writers import label_size, place_labels

    result = frame(BOXES)
    scale = 360 / 700  # draw_prediction's for a 360-pixel-high frame
    sizes = [label_size(distance_label(obj), scale) for obj in result.objects]
    rects = place_labels(sizes, [b[:2] for b in BOXES], 640, 360)
    for (l1, t1, r1, b1), (l2, t2, r2, b2) in itertools.combinations(rects, 2):
        assert r1 <= l2 or r2 <= l1 or b1 <= t2 or b2 <= t1  # disjoint rectangles
    assert all(0 <= left and r <= 640 and 0 <= top and b <= 360 for left, top, r, b in rects)
    # the first label sits where it always did: on top of its box's top-left corner
    assert rects[0][:2] == (300, 150 - sizes[0][1])
    # every label is seen in the picture: its colour fills part of its rectangle
    picture = draw_prediction(np.zeros((360, 640, 3), np.uint8), result)
    for obj, (left, top, right, bottom) in zip(result.objects, rects):
        patch = picture[top:bottom, left:right].reshape(-1, 3)
        share = (patch == CLASS_COLOURS[obj.cls]).all(axis=1).mean()
        assert share > 0.5, (obj.cls, share)
