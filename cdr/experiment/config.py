"""From composed configs to the plain objects of the core: `RunSpec`, built once per job.

The core takes plain Python values and can be used without Hydra; this module is where
OmegaConf nodes become those values. `RunSpec.from_config(cfg)` builds and checks every one of
them once, at start, so a bad setting stops the run before any work with a one-line message
that names the key; everything downstream takes the spec, not the config."""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from omegaconf import DictConfig, ListConfig, OmegaConf

from cdr import PROJECT_ROOT
from cdr.balancing import SamplingSpec
from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec
from cdr.errors import ConfigError
from cdr.losses import LOSSES
from cdr.models.backbone import check_input_settings
from cdr.models.decoders import DECODERS
from cdr.protocol import ProtocolSpec


def halving_widths(first: int, layers: int) -> ListConfig:
    """`layers` widths from `first`, each half the one before: the paper's shape of the
    regression block (512, 256, 128, 64, 32), so a search spans its depth and widths with two
    integers (conf/hparams_search/cdr_optuna.yaml). A ListConfig, not a list: OmegaConf.resolve
    (`--cfg job --resolve`) can set only config nodes in place of an interpolation."""
    return OmegaConf.create([int(first) >> i for i in range(int(layers))])


def resumed_folder(resume) -> str | None:
    """The run folder of `resume=<run folder>` (absolute), None without one or when it is no
    run folder (the job then says so, from a new folder)."""
    if resume in (None, "") or not (Path(str(resume)) / ".hydra" / "config.yaml").is_file():
        return None
    return os.path.abspath(str(resume))


_claimed_run_dirs: dict[str, str] = {}


def run_dir(resume, new: str) -> str:
    """hydra.run.dir: a resumed run goes on in its own folder, any other job in a new one.

    `new` is named by the start time to the second, so two jobs started in the same second (two
    shells, a script that starts runs in a loop) would share one folder and overwrite each
    other's checkpoints and metrics. The first job claims the folder by creating it (mkdir is
    atomic); a later one takes `<time>_1`, `<time>_2`, ... The claim is kept for the process, so
    every resolution of hydra.run.dir in one job gives the same folder."""
    resumed = resumed_folder(resume)
    if resumed:
        return resumed
    if new not in _claimed_run_dirs:
        _claimed_run_dirs[new] = _claim_new_folder(new)
    return _claimed_run_dirs[new]


def _claim_new_folder(path: str) -> str:
    """Create `path`, or `path_1`, `path_2`, ... where it exists; returns the one created."""
    candidate, n = path, 0
    while True:
        try:
            os.makedirs(candidate)
            return candidate
        except FileExistsError:
            n += 1
            candidate = f"{path}_{n}"


def output_subdir(resume) -> str | None:
    """hydra.output_subdir: none for a resumed run, whose .hydra/ keeps the config and the
    overrides it was started with."""
    return None if resumed_folder(resume) else ".hydra"


if not OmegaConf.has_resolver("cdr_run_dir"):
    OmegaConf.register_new_resolver("cdr_run_dir", run_dir)
if not OmegaConf.has_resolver("cdr_output_subdir"):
    OmegaConf.register_new_resolver("cdr_output_subdir", output_subdir)
if not OmegaConf.has_resolver("cdr_root"):
    OmegaConf.register_new_resolver("cdr_root", lambda: str(PROJECT_ROOT))
if not OmegaConf.has_resolver("cdr_halving_widths"):
    OmegaConf.register_new_resolver("cdr_halving_widths", halving_widths)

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


def protocol_spec(protocol: DictConfig) -> ProtocolSpec:
    """`cfg.protocol` -> ProtocolSpec."""
    return _build("protocol", ProtocolSpec.from_dict, protocol)


def sampling_spec(sampling: DictConfig) -> SamplingSpec:
    """`cfg.sampling` -> SamplingSpec."""
    return _build("sampling", SamplingSpec.from_dict, sampling)


@dataclass(frozen=True)
class DataSettings:
    """What preparing a data set needs: the data set, the crop settings and, for a generated
    data set, its generator settings (`python prepare.py`, `eval.py` and every job)."""
    data: DataSpec
    crop: CropSpec
    #: the synthetic generator's settings (conf/data/synthetic*.yaml), None for real data
    synthetic: dict | None = None

    @classmethod
    def from_config(cls, cfg: DictConfig, crop: CropSpec | None = None) -> DataSettings:
        """`crop` replaces the config's (eval.py: the checkpoint's crop settings)."""
        synthetic = cfg.data.get("synthetic")
        return cls(data=data_spec(cfg.data), crop=crop or crop_spec(cfg.crop),
                   synthetic=OmegaConf.to_container(synthetic, resolve=True)
                   if synthetic else None)


@dataclass(frozen=True)
class RunSpec:
    """Every setting of one training job, built and checked once (`from_config`)."""
    protocol: ProtocolSpec
    prepare: DataSettings
    sampling: SamplingSpec
    #: CDRModule's keyword arguments but the class weights, the camera and the prior's
    #: heights (`module_kwargs`)
    module: dict
    #: CDRDataModule's keyword arguments but the prepared data and the two specs
    datamodule: dict
    fast_path: bool
    #: fast path: stored views per minority training sample, and their seed
    aug_views: int
    features_seed: int

    @property
    def crop(self) -> CropSpec:
        return self.prepare.crop

    @classmethod
    def from_config(cls, cfg: DictConfig) -> RunSpec:
        """Check every setting that can be checked without the data; raise ConfigError."""
        protocol = protocol_spec(cfg.protocol)  # first: crop settings interpolate it
        prepare = DataSettings.from_config(cfg)
        sampling = sampling_spec(cfg.sampling)
        if sampling.train_objects is not None and protocol.split != "clean":
            raise ConfigError("sampling.train_objects: needs protocol=clean (the authors' split "
                              "resamples the pool before it splits)")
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
                raise ConfigError(f"datamodule.{key}: must be >= "
                                  f"{1 if key == 'batch_size' else 0}, got {value}")
        for key in ("max_epochs", "max_steps"):
            if cfg.trainer.get(key) == 0:
                raise ConfigError(f"trainer.{key}: 0 trains nothing (the test of an untrained "
                                  "model would look like a result); give >= 1")
        if int(cfg.aug_views) < 1:
            raise ConfigError(f"aug_views: must be >= 1, got {cfg.aug_views}")
        _build("backbone", check_input_settings, cfg.backbone.name,
               cfg.backbone.get("input_size"),
               None if cfg.backbone.get("taps") is None else list(cfg.backbone.taps))
        if cfg.backbone.pretrained and cfg.backbone.weights not in (None, ""):
            raise ConfigError("backbone.weights: give one source of weights, a file or "
                              "backbone.pretrained=true, not both")
        if cfg.fast_path and not cfg.backbone.freeze:
            raise ConfigError("fast_path: needs a frozen backbone (backbone.freeze=true)")
        module = {
            "backbone": OmegaConf.to_container(cfg.backbone, resolve=True),
            "crop": prepare.crop.as_dict(), "decoder": cfg.decoder.name, "loss": cfg.loss.name,
            "widths": list(cfg.model.widths), "normalize": protocol.normalize,
            "lr": float(cfg.model.lr), "save_backbone": cfg.model.save_backbone,
            "channels_last": bool(cfg.model.channels_last), "focal": protocol.focal,
            "box_inputs": bool(cfg.model.get("box_inputs", False)),
            "image_features": bool(cfg.model.get("image_features", True)),
            "protocol": protocol.name,
            "beta": float(cfg.beta), "seed": int(cfg.seed)}
        dm = cfg.datamodule
        datamodule = {
            "batch_size": int(dm.batch_size), "eval_batch_size": dm.eval_batch_size,
            "num_workers": int(dm.num_workers), "pin_memory": bool(dm.pin_memory),
            "seed": int(cfg.seed), "split_seed": int(dm.split_seed), "augment": bool(dm.augment),
            "beta": float(cfg.beta), "near_miss_device": cfg.sampling.device,
            # a head that takes the box inputs alone reads no crops
            "with_crops": bool(cfg.model.get("image_features", True))}
        return cls(protocol=protocol, prepare=prepare, sampling=sampling, module=module,
                   datamodule=datamodule, fast_path=bool(cfg.fast_path),
                   aug_views=int(cfg.aug_views), features_seed=int(cfg.features_seed))

    def module_kwargs(self, class_weights, camera: dict | None = None,
                      prior_heights=None) -> dict:
        """Keyword arguments of CDRModule (every one a saved hyperparameter)."""
        return {**self.module, "class_weights": [float(w) for w in class_weights],
                "camera": camera, "prior_heights": None if prior_heights is None
                else [float(h) for h in prior_heights]}


def validate(cfg: DictConfig) -> RunSpec:
    """The job's RunSpec; raises ConfigError on the first bad setting."""
    return RunSpec.from_config(cfg)


def _opt_str(value) -> str | None:
    return None if value in (None, "") else str(value)
