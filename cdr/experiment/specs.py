"""From composed configs to the plain objects of the core: one spec per entry point, built
once per job.

The core takes plain Python values and can be used without Hydra; this module is where
OmegaConf nodes become those values. `RunSpec.from_config(cfg)` (train.py), `EvalSpec`
(eval.py), `PredictSpec` (predict.py) and `DataSettings` (prepare.py) build and check every
setting once, at start, so a bad one stops the job before any work with a one-line message
that names the key; everything downstream takes the spec, not the config.

The protocol reaches the code by one route: `conf/protocol/*.yaml` -> `ProtocolSpec`, from which
the crop settings (`ProtocolSpec.crop`), the backbone settings (`ProtocolSpec.backbone`), the
module's input normalisation and focal lengths (`ModuleSpec`) and the DataModule's sampling
switches (it takes the ProtocolSpec) are built here."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec
from cdr.errors import ConfigError
from cdr.experiment.checks import check_instantiated, choice, number
from cdr.method.balancing import SamplingSpec
from cdr.method.losses import LOSSES
from cdr.method.protocol import ProtocolSpec
from cdr.models.backbone import check_input_settings
from cdr.models.decoders import DECODERS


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


def _opt_str(value) -> str | None:
    return None if value in (None, "") else str(value)


def data_spec(data: DictConfig) -> DataSpec:
    """`cfg.data` -> DataSpec."""
    return _build("data", lambda: DataSpec(
        name=data.name, root=str(data.root), layout=data.layout, boxes=data.boxes,
        detections=_opt_str(data.detections), disparities=_opt_str(data.disparities),
        conf_threshold=number(data.conf_threshold, "data.conf_threshold"),
        pool_lists=[str(p) for p in data.splits.pool],
        test_lists=[str(p) for p in data.splits.test],
        depth_value=data.depth_value, cache_dir=str(data.cache_dir),
        num_workers=number(data.num_workers, "data.num_workers", int),
        strict=bool(data.strict)))


def synthetic_settings(data: DictConfig) -> dict | None:
    """A generated data set's generator settings (conf/data/synthetic*.yaml), None for real
    data."""
    synthetic = data.get("synthetic")
    return OmegaConf.to_container(synthetic, resolve=True) if synthetic else None


def protocol_spec(protocol: DictConfig) -> ProtocolSpec:
    """`cfg.protocol` -> ProtocolSpec."""
    return _build("protocol", ProtocolSpec.from_dict, protocol)


def crop_spec(crop: DictConfig, protocol: ProtocolSpec) -> CropSpec:
    """`cfg.crop` under `protocol` -> CropSpec (the protocol sets its three switches)."""
    return _build("crop", protocol.crop, cfactor=number(crop.cfactor, "crop.cfactor"),
                  rfactor=number(crop.rfactor, "crop.rfactor"), filter=crop.filter)


def sampling_spec(sampling: DictConfig) -> SamplingSpec:
    """`cfg.sampling` -> SamplingSpec."""
    numbers = {key: number(sampling.get(key), f"sampling.{key}", kind,
                           optional=key == "train_objects")
               for key, kind in (("majority_size", int), ("oversample_factor", int), ("kn", int),
                                 ("valid_fraction", float), ("train_objects", int))}
    return _build("sampling", SamplingSpec.from_dict, {**sampling, **numbers})


def job_overrides() -> tuple[str, ...]:
    """The command-line overrides of the running Hydra job (none outside one)."""
    return tuple(HydraConfig.get().overrides.task) if HydraConfig.initialized() else ()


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
        """`crop`: the crop settings to prepare (eval.py: the checkpoint's); by default the
        config's, under its protocol (prepare.py)."""
        return cls(data=data_spec(cfg.data),
                   crop=crop or crop_spec(cfg.crop, protocol_spec(cfg.protocol)),
                   synthetic=synthetic_settings(cfg.data))


@dataclass(frozen=True)
class ModuleSpec:
    """CDRModule's settings but those the data gives (class weights, camera, prior heights)
    and the run's seed and β (RunSpec)."""
    #: build_backbone's keyword arguments, `train_mode` from the protocol
    backbone: dict
    crop: CropSpec
    decoder: str
    loss: str
    widths: list[int]
    #: the protocol's input normalisation and decoder focal lengths, and its name
    normalize: bool
    focal: str
    protocol: str
    lr: float
    save_backbone: bool | str
    channels_last: bool
    box_inputs: bool
    image_features: bool
    feature_dropout: float

    @classmethod
    def from_config(cls, cfg: DictConfig, protocol: ProtocolSpec, crop: CropSpec) -> ModuleSpec:
        choice(cfg.loss.name, "loss.name", LOSSES)
        choice(cfg.decoder.name, "decoder.name", sorted(DECODERS))
        lr = number(cfg.model.lr, "model.lr")
        if not lr > 0:
            raise ConfigError(f"model.lr: must be > 0, got {cfg.model.lr}")
        widths = [number(w, "model.widths", int) for w in cfg.model.widths or []]
        if not widths or any(w < 1 for w in widths):
            raise ConfigError(f"model.widths: need one or more positive widths, got "
                              f"{list(cfg.model.widths or [])}")
        choice(cfg.model.save_backbone, "model.save_backbone", ("auto", True, False))
        feature_dropout = number(cfg.model.get("feature_dropout", 0.0), "model.feature_dropout")
        if not 0.0 <= feature_dropout < 1.0:
            raise ConfigError(f"model.feature_dropout: must be in [0, 1), got "
                              f"{cfg.model.feature_dropout}")
        _build("backbone", check_input_settings, cfg.backbone.name,
               cfg.backbone.get("input_size"),
               None if cfg.backbone.get("taps") is None else list(cfg.backbone.taps))
        if cfg.backbone.pretrained and cfg.backbone.weights not in (None, ""):
            raise ConfigError("backbone.weights: give one source of weights, a file or "
                              "backbone.pretrained=true, not both")
        return cls(
            backbone=_build("backbone", protocol.backbone,
                            OmegaConf.to_container(cfg.backbone, resolve=True)),
            crop=crop, decoder=cfg.decoder.name, loss=cfg.loss.name, widths=widths,
            normalize=protocol.normalize, focal=protocol.focal, protocol=protocol.name, lr=lr,
            save_backbone=cfg.model.save_backbone, channels_last=bool(cfg.model.channels_last),
            box_inputs=bool(cfg.model.get("box_inputs", False)),
            image_features=bool(cfg.model.get("image_features", True)),
            feature_dropout=feature_dropout)


@dataclass(frozen=True)
class DataModuleSpec:
    """CDRDataModule's loader settings (conf/datamodule/), beside the prepared data, the
    protocol and the sampling spec it also takes."""
    batch_size: int
    eval_batch_size: int | None
    num_workers: int
    split_seed: int
    pin_memory: bool
    augment: bool
    #: where near-miss balancing scores the crops (sampling.device)
    near_miss_device: str
    #: a head that takes the box inputs alone reads no crops
    with_crops: bool

    @classmethod
    def from_config(cls, cfg: DictConfig) -> DataModuleSpec:
        dm = cfg.datamodule
        loader = {key: number(dm[key], f"datamodule.{key}", int)
                  for key in ("batch_size", "num_workers", "split_seed")}
        for key, least in (("batch_size", 1), ("num_workers", 0)):
            if loader[key] < least:
                raise ConfigError(f"datamodule.{key}: must be >= {least}, got {dm[key]}")
        return cls(**loader, eval_batch_size=number(dm.eval_batch_size,
                                                    "datamodule.eval_batch_size", int,
                                                    optional=True),
                   pin_memory=bool(dm.pin_memory), augment=bool(dm.augment),
                   near_miss_device=cfg.sampling.device,
                   with_crops=bool(cfg.model.get("image_features", True)))


@dataclass(frozen=True)
class JobSpec:
    """Where a training job writes and what it reports, beside what it computes."""
    output_dir: Path
    data_name: str
    test: bool
    #: the validation metric a sweeper optimises (returned by the job)
    optimized_metric: str
    #: the job's command-line overrides (a resumed run: those it was started with)
    overrides: tuple[str, ...]
    #: the run folder `resume=` continues, and the overrides applied on resuming
    resume: str | None
    resume_overrides: tuple[str, ...]
    #: the nodes Lightning's objects are instantiated from (`_target_`), resolved
    trainer: dict
    callbacks: dict
    loggers: dict

    @classmethod
    def from_config(cls, cfg: DictConfig) -> JobSpec:
        for key in ("max_epochs", "max_steps"):
            if cfg.trainer.get(key) == 0:
                raise ConfigError(f"trainer.{key}: 0 trains nothing (the test of an untrained "
                                  "model would look like a result); give >= 1")
        check_instantiated(cfg)
        resume = _opt_str(cfg.get("resume"))

        def plain(key: str) -> dict:
            node = cfg.get(key)
            return OmegaConf.to_container(node, resolve=True) if node else {}

        return cls(output_dir=Path(cfg.paths.output_dir), data_name=cfg.data.name,
                   test=bool(cfg.test), optimized_metric=cfg.optimized_metric,
                   overrides=started_overrides(cfg), resume=resume,
                   resume_overrides=tuple(cfg.get("resume_overrides") or ()),
                   trainer=plain("trainer"), callbacks=plain("callbacks"),
                   loggers=plain("logger"))


def started_overrides(cfg: DictConfig) -> tuple[str, ...]:
    """The job's command-line overrides; a resumed run's (`resume=`) are those it was started
    with, as its folder saved them."""
    if cfg.get("resume"):
        saved = Path(cfg.resume) / ".hydra" / "overrides.yaml"
        return tuple(str(o) for o in OmegaConf.load(saved)) if saved.is_file() else ()
    return job_overrides()


@dataclass(frozen=True)
class RunSpec:
    """Every setting of one training job, built and checked once (`from_config`)."""
    protocol: ProtocolSpec
    prepare: DataSettings
    sampling: SamplingSpec
    module: ModuleSpec
    datamodule: DataModuleSpec
    #: None for a spec of the caches alone (`from_config(cfg, job=False)`)
    job: JobSpec | None
    #: run seed (model init, sampling draws, epoch order, augmentation) and class-weight β
    seed: int
    beta: float
    fast_path: bool
    #: fast path: stored views per minority training sample, and their seed
    aug_views: int
    features_seed: int
    #: torch's intra-op threads (None: torch's default)
    threads: int | None = None

    @property
    def crop(self) -> CropSpec:
        return self.prepare.crop

    @classmethod
    def from_config(cls, cfg: DictConfig, job: bool = True) -> RunSpec:
        """Check every setting that can be checked without the data; raise ConfigError.
        `job=False`: the settings of what the job computes, without where it writes (a
        multirun prepares its jobs' caches before any job, and so any output folder, exists)."""
        protocol = protocol_spec(cfg.protocol)
        prepare = DataSettings.from_config(cfg, crop_spec(cfg.crop, protocol))
        sampling = sampling_spec(cfg.sampling)
        if sampling.train_objects is not None and protocol.split != "clean":
            raise ConfigError("sampling.train_objects: needs protocol=clean (the authors' split "
                              "resamples the pool before it splits)")
        beta = number(cfg.beta, "beta")
        if not 0 <= beta < 1:
            raise ConfigError(f"beta: must be in [0, 1), got {cfg.beta}")
        module = ModuleSpec.from_config(cfg, protocol, prepare.crop)
        datamodule = DataModuleSpec.from_config(cfg)
        job = JobSpec.from_config(cfg) if job else None
        aug_views = number(cfg.aug_views, "aug_views", int)
        if aug_views < 1:
            raise ConfigError(f"aug_views: must be >= 1, got {cfg.aug_views}")
        if cfg.fast_path and not module.backbone["freeze"]:
            raise ConfigError("fast_path: needs a frozen backbone (backbone.freeze=true)")
        return cls(protocol=protocol, prepare=prepare, sampling=sampling, module=module,
                   datamodule=datamodule, job=job, seed=number(cfg.seed, "seed", int),
                   beta=beta, fast_path=bool(cfg.fast_path), aug_views=aug_views,
                   features_seed=number(cfg.features_seed, "features_seed", int),
                   threads=number(cfg.get("threads"), "threads", int, optional=True))

    def module_kwargs(self, class_weights, camera: dict | None = None,
                      prior_heights=None) -> dict:
        """Keyword arguments of CDRModule (every one a saved hyperparameter)."""
        m = self.module
        return {"backbone": m.backbone, "crop": m.crop.as_dict(), "decoder": m.decoder,
                "loss": m.loss, "widths": list(m.widths), "normalize": m.normalize, "lr": m.lr,
                "save_backbone": m.save_backbone, "channels_last": m.channels_last,
                "focal": m.focal, "box_inputs": m.box_inputs,
                "image_features": m.image_features, "feature_dropout": m.feature_dropout,
                "protocol": m.protocol,
                "beta": self.beta, "seed": self.seed,
                "class_weights": [float(w) for w in class_weights], "camera": camera,
                "prior_heights": None if prior_heights is None
                else [float(h) for h in prior_heights]}

    def datamodule_kwargs(self) -> dict:
        """Keyword arguments of CDRDataModule but the prepared data and the two specs."""
        d = self.datamodule
        return {"batch_size": d.batch_size, "num_workers": d.num_workers,
                "split_seed": d.split_seed, "eval_batch_size": d.eval_batch_size,
                "pin_memory": d.pin_memory, "seed": self.seed, "augment": d.augment,
                "beta": self.beta, "near_miss_device": d.near_miss_device,
                "with_crops": d.with_crops}

    def hyperparameters(self) -> dict:
        """The settings shown beside the final metrics (TensorBoard's HPARAMS tab): those the
        job ran with, the crop factor included as the crop actually used."""
        return {"seed": self.seed, "protocol": self.protocol.name,
                "sampling": self.sampling.strategy, "loss": self.module.loss,
                "decoder": self.module.decoder, "cfactor": self.crop.cfactor,
                "beta": self.beta, "backbone": self.module.backbone["name"],
                "lr": self.module.lr, "batch_size": self.datamodule.batch_size,
                "fast_path": self.fast_path, "data": self.job.data_name}


#: eval.py's `split=`: which source splits of the table are tested
EVAL_SPLITS = {"test": ("test",), "pool": ("pool",), "all": ("pool", "test")}


@dataclass(frozen=True)
class EvalSpec:
    """Every setting of eval.py (conf/eval.yaml): the checkpoint, the data set to test it on
    (prepared with the checkpoint's crop settings) and the test's settings."""
    ckpt: str
    data: DataSpec
    synthetic: dict | None
    split: str
    batch_size: int
    accelerator: str
    output_dir: Path
    overrides: tuple[str, ...]

    @classmethod
    def from_config(cls, cfg: DictConfig) -> EvalSpec:
        return cls(ckpt=str(cfg.ckpt), data=data_spec(cfg.data),
                   synthetic=synthetic_settings(cfg.data),
                   split=choice(cfg.split, "split", tuple(EVAL_SPLITS)),
                   batch_size=number(cfg.batch_size, "batch_size", int),
                   accelerator=str(cfg.accelerator), output_dir=Path(cfg.paths.output_dir),
                   overrides=job_overrides())

    def data_settings(self, crop: CropSpec) -> DataSettings:
        return DataSettings(data=self.data, crop=crop, synthetic=self.synthetic)


#: predict.py's box sources: setting -> BoxSource kind
BOX_SOURCE_KINDS = {"detections": "detections", "labels": "labels", "boxes": "json"}


@dataclass(frozen=True)
class PredictSpec:
    """Every setting of predict.py (conf/predict.yaml)."""
    ckpt: str
    images: str
    #: (BoxSource kind, path) of the one box source given, None: none
    boxes: tuple[str, Path] | None
    conf_threshold: float
    calib: str | None
    fx: float | None
    fy: float | None
    out: Path
    draw: bool
    strict: bool
    device: str
    threads: int | None

    @classmethod
    def from_config(cls, cfg: DictConfig) -> PredictSpec:
        c = OmegaConf.to_container(cfg, resolve=True)
        given = [k for k in BOX_SOURCE_KINDS if c.get(k) not in (None, "")]
        if len(given) > 1:
            raise ConfigError(f"{', '.join(given)}: give one box source")
        calib = _opt_str(c.get("calib"))
        if c.get("fx") is None and calib is None:
            raise ConfigError("fx: give fx (and fy) in pixels, or calib=<KITTI calib file or "
                              "folder>")
        if c.get("fx") is not None and calib is not None:
            raise ConfigError("calib, fx: give one source of focal lengths, calib or fx (and "
                              "fy)")
        return cls(ckpt=str(c["ckpt"]), images=str(c["images"]),
                   boxes=(BOX_SOURCE_KINDS[given[0]], Path(c[given[0]])) if given else None,
                   conf_threshold=number(c["conf_threshold"], "conf_threshold"), calib=calib,
                   fx=number(c.get("fx"), "fx", optional=True),
                   fy=number(c.get("fy"), "fy", optional=True), out=Path(c["out"]),
                   draw=bool(c.get("draw", True)), strict=bool(c.get("strict", False)),
                   device=c.get("device") or "cpu",
                   threads=number(c.get("threads"), "threads", int, optional=True))
