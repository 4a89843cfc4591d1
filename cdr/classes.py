"""The class table: the seven road-agent classes C0..C6 and how detector and label types map
onto them (docs/method.md §2). Every other module takes class facts from here."""

from __future__ import annotations

#: C0..C6 in index order; the index is the class id stored everywhere (table, batches, metrics).
CLASS_NAMES: tuple[str, ...] = ("person", "bicycle", "car", "motorcycle", "bus", "train", "truck")
NUM_CLASSES = len(CLASS_NAMES)

#: The majority class (downsampled by the balancing strategies).
MAJORITY_CLASS = CLASS_NAMES.index("car")

#: COCO ids (YOLOv5's 80-class output) of the seven classes. The authors relabel COCO id c as
#: c for c < 4, else c - 1 (COCO 4 is "airplane", which is not used).
COCO_TO_CLASS: dict[int, int] = {0: 0, 1: 1, 2: 2, 3: 3, 5: 4, 6: 5, 7: 6}
CLASS_TO_COCO: dict[int, int] = {c: coco for coco, c in COCO_TO_CLASS.items()}

#: KITTI label_2 types. `Misc` and `DontCare` are dropped (absent here). `Bus`, `Motorcycle`
#: and `Train` are not KITTI types; the synthetic data writes them.
KITTI_TYPE_TO_CLASS: dict[str, int] = {
    "Car": 2,
    "Van": 2,
    "Truck": 6,
    "Pedestrian": 0,
    "Person_sitting": 0,
    "Cyclist": 1,
    "Tram": 5,
    "Bus": 4,
    "Motorcycle": 3,
    "Train": 5,
}
#: Types that appear in KITTI labels and are dropped on purpose (not an error).
KITTI_IGNORED_TYPES: frozenset[str] = frozenset({"Misc", "DontCare"})


def class_name(cls: int) -> str:
    """`class_name(2)` -> "car" (C2)."""
    return CLASS_NAMES[int(cls)]


def class_table() -> dict:
    """The table as plain data, for checkpoints and result files (a checkpoint predicts on its
    own, without this module's version at hand)."""
    return {
        "names": list(CLASS_NAMES),
        "coco_to_class": {str(k): v for k, v in COCO_TO_CLASS.items()},
        "kitti_type_to_class": dict(KITTI_TYPE_TO_CLASS),
        "majority_class": MAJORITY_CLASS,
    }
