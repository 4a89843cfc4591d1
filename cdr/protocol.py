"""The two protocols (docs/method.md §22): the switches where the authors' code and the clean
protocol differ, the values each switch takes, and their checks — the one place that knows
them (balancing, near-miss and crops take their allowed values from here)."""

from __future__ import annotations

from dataclasses import dataclass, fields

PROTOCOLS = ("authors", "clean")
PROTOCOL_CHOICES = {"padding": ("authors", "clean"), "box_norm": ("nominal", "frame"),
                    "train_mode": ("authors", "eval"), "split": ("authors", "clean"),
                    "oversample": ("random", "copy"), "near_miss": ("authors", "clean"),
                    "weight_counts": ("authors", "clean"), "centre": ("float32", "exact"),
                    "focal": ("fixed", "calib")}


@dataclass(frozen=True)
class ProtocolSpec:
    """The switches where the two protocols differ (conf/protocol/*.yaml)."""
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
        if self.name not in PROTOCOLS:
            raise ValueError(f"protocol.name: must be one of {PROTOCOLS}, got {self.name!r}")
        for key, allowed in PROTOCOL_CHOICES.items():
            if getattr(self, key) not in allowed:
                raise ValueError(f"protocol.{key}: must be one of {allowed}, "
                                 f"got {getattr(self, key)!r}")

    @classmethod
    def from_dict(cls, values) -> ProtocolSpec:
        """From a mapping holding (at least) every switch, e.g. the `protocol` config node."""
        return cls(**{f.name: values[f.name] for f in fields(cls)})
