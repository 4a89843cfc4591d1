"""From composed configs to the plain objects of the core (DataSpec, CropSpec ...).

The core takes plain Python values and can be used without Hydra; this module is where
OmegaConf nodes become those values. `validate(cfg)` builds every one of them at start, so a
bad setting stops the run before any work with a one-line message that names the key."""

from __future__ import annotations

import re
from pathlib import Path

from omegaconf import DictConfig, ListConfig, OmegaConf

from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec
from cdr.errors import ConfigError

#: the checkout: conf/ and the entry points live here
PROJECT_ROOT = Path(__file__).resolve().parents[1]


def halving_widths(first: int, layers: int) -> ListConfig:
    """`layers` widths from `first`, each half the one before: the paper's shape of the
    regression block (512, 256, 128, 64, 32), so a search spans its depth and widths with two
    integers (conf/hparams_search/cdr_optuna.yaml). A ListConfig, not a list: OmegaConf.resolve
    (`--cfg job --resolve`) can set only config nodes in place of an interpolation."""
    return OmegaConf.create([int(first) >> i for i in range(int(layers))])


if not OmegaConf.has_resolver("cdr_root"):
    OmegaConf.register_new_resolver("cdr_root", lambda: str(PROJECT_ROOT))
if not OmegaConf.has_resolver("cdr_halving_widths"):
    OmegaConf.register_new_resolver("cdr_halving_widths", halving_widths)

PROTOCOLS = ("authors", "clean")
PROTOCOL_CHOICES = {"padding": ("authors", "clean"), "box_norm": ("nominal", "frame"),
                    "centre": ("float32", "exact"), "focal": ("fixed", "calib"),
                    "train_mode": ("authors", "eval"), "split": ("authors", "clean"),
                    "oversample": ("random", "copy"), "near_miss": ("authors", "clean"),
                    "weight_counts": ("authors", "clean")}


def _wrap(prefix: str, err: Exception) -> ConfigError:
    """"cfactor: must be > 0" raised under `crop` -> "crop.cfactor: must be > 0"."""
    msg = " ".join(str(err).split())
    if msg.startswith(prefix):
        return ConfigError(msg)
    key = re.match(r"^([A-Za-z_][\w.]*): ", msg)
    return ConfigError(f"{prefix}.{msg}" if key else f"{prefix}: {msg}")


def _build(prefix: str, fn, *args, **kwargs):
    try:
        return fn(*args, **kwargs)
    except (ValueError, TypeError) as err:
        raise _wrap(prefix, err) from None


def data_spec(data: DictConfig) -> DataSpec:
    """`cfg.data` -> DataSpec."""
    return _build("data", lambda: DataSpec(
        name=data.name, root=str(data.root), layout=data.layout, boxes=data.boxes,
        detections=_opt_str(data.detections), disparities=_opt_str(data.disparities),
        conf_threshold=float(data.conf_threshold),
        pool_lists=[str(p) for p in data.splits.pool],
        test_lists=[str(p) for p in data.splits.test],
        depth_value=data.depth_value, cache_dir=str(data.cache_dir),
        num_workers=int(data.num_workers), strict=bool(data.strict)))


def crop_spec(crop: DictConfig) -> CropSpec:
    """`cfg.crop` -> CropSpec."""
    return _build("crop", lambda: CropSpec(
        cfactor=float(crop.cfactor), rfactor=float(crop.rfactor), filter=crop.filter,
        padding=crop.padding, box_norm=crop.box_norm, centre=crop.centre))


def protocol_spec(protocol: DictConfig):
    from cdr.datamodule import ProtocolSpec

    if protocol.name not in PROTOCOLS:
        raise ConfigError(f"protocol.name: must be one of {PROTOCOLS}, got {protocol.name!r}")
    for key, allowed in PROTOCOL_CHOICES.items():
        if protocol[key] not in allowed:
            raise ConfigError(f"protocol.{key}: must be one of {allowed}, got {protocol[key]!r}")
    return ProtocolSpec(**{k: protocol[k] for k in ProtocolSpec.__dataclass_fields__})


def sampling_spec(sampling: DictConfig):
    from cdr.datamodule import SamplingSpec

    return _build("sampling", lambda: SamplingSpec(
        strategy=sampling.strategy, majority_size=int(sampling.majority_size),
        oversample_factor=int(sampling.oversample_factor), kn=int(sampling.kn),
        valid_fraction=float(sampling.valid_fraction)))


def module_kwargs(cfg: DictConfig, class_weights, camera: dict | None = None) -> dict:
    """Keyword arguments of CDRModule (every one a saved hyperparameter)."""
    return {
        "backbone": OmegaConf.to_container(cfg.backbone, resolve=True),
        "crop": crop_spec(cfg.crop).as_dict(), "class_weights": [float(w) for w in class_weights],
        "decoder": cfg.decoder.name, "loss": cfg.loss.name, "widths": list(cfg.model.widths),
        "normalize": bool(cfg.protocol.normalize), "lr": float(cfg.model.lr),
        "save_backbone": cfg.model.save_backbone, "channels_last": bool(cfg.model.channels_last),
        "focal": cfg.protocol.focal, "protocol": cfg.protocol.name, "beta": float(cfg.beta),
        "seed": int(cfg.seed), "camera": camera}


def validate(cfg: DictConfig) -> None:
    """Check every setting that can be checked without the data; raise ConfigError."""
    from cdr.losses import LOSSES
    from cdr.models.decoders import DECODERS

    protocol_spec(cfg.protocol)  # first: crop settings interpolate it
    data_spec(cfg.data)
    crop_spec(cfg.crop)
    sampling_spec(cfg.sampling)
    if cfg.loss.name not in LOSSES:
        raise ConfigError(f"loss.name: must be one of {LOSSES}, got {cfg.loss.name!r}")
    if cfg.decoder.name not in DECODERS:
        raise ConfigError(f"decoder.name: must be one of {sorted(DECODERS)}, "
                          f"got {cfg.decoder.name!r}")
    if not 0 <= float(cfg.beta) < 1:
        raise ConfigError(f"beta: must be in [0, 1), got {cfg.beta}")
    if not float(cfg.model.lr) > 0:
        raise ConfigError(f"model.lr: must be > 0, got {cfg.model.lr}")
    if not cfg.model.widths or any(int(w) < 1 for w in cfg.model.widths):
        raise ConfigError(f"model.widths: need one or more positive widths, got "
                          f"{list(cfg.model.widths)}")
    if cfg.model.save_backbone not in ("auto", True, False):
        raise ConfigError(f"model.save_backbone: auto, true or false, got "
                          f"{cfg.model.save_backbone!r}")
    for key in ("batch_size", "num_workers"):
        value = cfg.datamodule[key]
        if int(value) < (1 if key == "batch_size" else 0):
            raise ConfigError(f"datamodule.{key}: must be >= {1 if key == 'batch_size' else 0}"
                              f", got {value}")
    if int(cfg.aug_views) < 1:
        raise ConfigError(f"aug_views: must be >= 1, got {cfg.aug_views}")
    if cfg.fast_path and not cfg.backbone.freeze:
        raise ConfigError("fast_path: needs a frozen backbone (backbone.freeze=true)")


def _opt_str(value) -> str | None:
    return None if value in (None, "") else str(value)
