"""The two protocols (docs/method.md §22): the switches where the authors' code and the clean
protocol differ, the values each switch takes, and their checks — the one place that knows
them (balancing, near-miss and crops take their allowed values from here)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from cdr.data.crops import BOX_NORMS, CENTRES, PADDING_MODES, CropSpec
from cdr.errors import check_choice
from cdr.models.backbone import TRAIN_MODES
from cdr.models.decoders import FOCAL_MODES

PROTOCOLS = ("authors", "clean")
#: the values of each switch: the crop's and the model's from the code that acts on them, the
#: sampling switches' here (cdr.method.balancing and cdr.method.near_miss take them from here)
PROTOCOL_CHOICES = {"padding": PADDING_MODES, "box_norm": BOX_NORMS, "centre": CENTRES,
                    "train_mode": TRAIN_MODES, "focal": FOCAL_MODES,
                    "split": ("authors", "clean"), "oversample": ("random", "copy"),
                    "near_miss": ("authors", "clean"), "weight_counts": ("authors", "clean")}


@dataclass(frozen=True)
class ProtocolSpec:
    """The switches where the two protocols differ (conf/protocol/*.yaml), and where each is
    read: `padding`, `box_norm`, `centre` by the crop (`crop()`), `train_mode` by the backbone
    (`backbone()`), `normalize` and `focal` by the model (cdr.experiment.specs.ModuleSpec),
    `split`, `oversample`, `near_miss`, `weight_counts` by the DataModule's balancing."""
    name: str = "authors"
    padding: str = "authors"
    box_norm: str = "nominal"
    normalize: bool = False
    train_mode: str = "authors"
    split: str = "authors"
    oversample: str = "random"
    near_miss: str = "authors"
    weight_counts: str = "authors"
    centre: str = "float32"
    focal: str = "fixed"

    def __post_init__(self):
        check_choice("protocol.name", self.name, PROTOCOLS)
        for key, allowed in PROTOCOL_CHOICES.items():
            check_choice(f"protocol.{key}", getattr(self, key), allowed)

    @classmethod
    def from_dict(cls, values) -> ProtocolSpec:
        """From a mapping holding (at least) every switch, e.g. the `protocol` config node."""
        return cls(**{f.name: values[f.name] for f in fields(cls)})

    def crop(self, cfactor: float, rfactor: float, filter: str) -> CropSpec:
        """The crop settings under this protocol: its padding, box normalisation and centre
        arithmetic beside the crop factor, the working-size factor and the resize filter."""
        return CropSpec(cfactor=cfactor, rfactor=rfactor, filter=filter, padding=self.padding,
                        box_norm=self.box_norm, centre=self.centre)

    def backbone(self, settings: dict) -> dict:
        """`build_backbone`'s keyword arguments (conf/backbone/) under this protocol: its
        `train_mode` for a frozen backbone in training."""
        if "train_mode" in settings:
            raise ValueError("backbone.train_mode: set by the protocol (protocol.train_mode), "
                             "not by the backbone")
        return {**settings, "train_mode": self.train_mode}
