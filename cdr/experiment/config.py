"""From composed configs to the plain objects of the core: `RunSpec`, built once per job.

The core takes plain Python values and can be used without Hydra; this module is where
OmegaConf nodes become those values. `RunSpec.from_config(cfg)` builds and checks every one of
them once, at start, so a bad setting stops the run before any work with a one-line message
that names the key; everything downstream takes the spec, not the config."""

from __future__ import annotations

import difflib
import inspect
import os
import re
import types
import typing
from dataclasses import dataclass
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import OverrideType
from hydra.utils import get_object
from omegaconf import DictConfig, ListConfig, OmegaConf

from cdr import PROJECT_ROOT
from cdr.data.crops import CropSpec
from cdr.data.prepare import DataSpec
from cdr.errors import ConfigError
from cdr.method.balancing import SamplingSpec
from cdr.method.losses import LOSSES
from cdr.method.protocol import ProtocolSpec
from cdr.models.backbone import check_input_settings
from cdr.models.decoders import DECODERS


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

def number(value, key: str, kind: type = float, optional: bool = False):
    """A numeric setting as `kind` (int or float); anything else — a word, a bool, a
    fraction for an integer — is a one-line ConfigError naming `key`."""
    if value is None and optional:
        return None
    try:
        if isinstance(value, bool) or value is None:
            raise ValueError
        as_float = float(value)
        if kind is int and not as_float.is_integer():
            raise ValueError
    except (TypeError, ValueError):
        raise ConfigError(f"{key}: must be {'an integer' if kind is int else 'a number'}"
                          f"{' or null' if optional else ''}, got {value!r}") from None
    return int(as_float) if kind is int else as_float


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
        conf_threshold=number(data.conf_threshold, "data.conf_threshold"),
        pool_lists=[str(p) for p in data.splits.pool],
        test_lists=[str(p) for p in data.splits.test],
        depth_value=data.depth_value, cache_dir=str(data.cache_dir),
        num_workers=number(data.num_workers, "data.num_workers", int),
        strict=bool(data.strict)))


def crop_spec(crop: DictConfig) -> CropSpec:
    """`cfg.crop` -> CropSpec."""
    return _build("crop", lambda: CropSpec(
        cfactor=number(crop.cfactor, "crop.cfactor"), rfactor=number(crop.rfactor, "crop.rfactor"),
        filter=crop.filter,
        padding=crop.padding, box_norm=crop.box_norm, centre=crop.centre))


def protocol_spec(protocol: DictConfig) -> ProtocolSpec:
    """`cfg.protocol` -> ProtocolSpec."""
    return _build("protocol", ProtocolSpec.from_dict, protocol)


def sampling_spec(sampling: DictConfig) -> SamplingSpec:
    """`cfg.sampling` -> SamplingSpec."""
    numbers = {key: number(sampling.get(key), f"sampling.{key}", kind,
                           optional=key == "train_objects")
               for key, kind in (("majority_size", int), ("oversample_factor", int), ("kn", int),
                                 ("valid_fraction", float), ("train_objects", int))}
    return _build("sampling", SamplingSpec.from_dict, {**sampling, **numbers})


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
    #: torch's intra-op threads (None: torch's default)
    threads: int | None = None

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
        beta, lr = number(cfg.beta, "beta"), number(cfg.model.lr, "model.lr")
        seed = number(cfg.seed, "seed", int)
        if not 0 <= beta < 1:
            raise ConfigError(f"beta: must be in [0, 1), got {cfg.beta}")
        if not lr > 0:
            raise ConfigError(f"model.lr: must be > 0, got {cfg.model.lr}")
        widths = [number(w, "model.widths", int) for w in cfg.model.widths or []]
        if not widths or any(w < 1 for w in widths):
            raise ConfigError(f"model.widths: need one or more positive widths, got "
                              f"{list(cfg.model.widths or [])}")
        if cfg.model.save_backbone not in ("auto", True, False):
            raise ConfigError(f"model.save_backbone: auto, true or false, got "
                              f"{cfg.model.save_backbone!r}")
        dm = cfg.datamodule
        loader = {key: number(dm[key], f"datamodule.{key}", int)
                  for key in ("batch_size", "num_workers", "split_seed")}
        for key, least in (("batch_size", 1), ("num_workers", 0)):
            if loader[key] < least:
                raise ConfigError(f"datamodule.{key}: must be >= {least}, got {dm[key]}")
        for key in ("max_epochs", "max_steps"):
            if cfg.trainer.get(key) == 0:
                raise ConfigError(f"trainer.{key}: 0 trains nothing (the test of an untrained "
                                  "model would look like a result); give >= 1")
        aug_views = number(cfg.aug_views, "aug_views", int)
        if aug_views < 1:
            raise ConfigError(f"aug_views: must be >= 1, got {cfg.aug_views}")
        _build("backbone", check_input_settings, cfg.backbone.name,
               cfg.backbone.get("input_size"),
               None if cfg.backbone.get("taps") is None else list(cfg.backbone.taps))
        if cfg.backbone.pretrained and cfg.backbone.weights not in (None, ""):
            raise ConfigError("backbone.weights: give one source of weights, a file or "
                              "backbone.pretrained=true, not both")
        check_instantiated(cfg)
        if cfg.fast_path and not cfg.backbone.freeze:
            raise ConfigError("fast_path: needs a frozen backbone (backbone.freeze=true)")
        module = {
            "backbone": OmegaConf.to_container(cfg.backbone, resolve=True),
            "crop": prepare.crop.as_dict(), "decoder": cfg.decoder.name, "loss": cfg.loss.name,
            "widths": widths, "normalize": protocol.normalize,
            "lr": lr, "save_backbone": cfg.model.save_backbone,
            "channels_last": bool(cfg.model.channels_last), "focal": protocol.focal,
            "box_inputs": bool(cfg.model.get("box_inputs", False)),
            "image_features": bool(cfg.model.get("image_features", True)),
            "protocol": protocol.name,
            "beta": beta, "seed": seed}
        datamodule = {
            **loader, "eval_batch_size": number(dm.eval_batch_size, "datamodule.eval_batch_size",
                                                int, optional=True),
            "pin_memory": bool(dm.pin_memory), "seed": seed, "augment": bool(dm.augment),
            "beta": beta, "near_miss_device": cfg.sampling.device,
            # a head that takes the box inputs alone reads no crops
            "with_crops": bool(cfg.model.get("image_features", True))}
        return cls(protocol=protocol, prepare=prepare, sampling=sampling, module=module,
                   datamodule=datamodule, fast_path=bool(cfg.fast_path), aug_views=aug_views,
                   features_seed=number(cfg.features_seed, "features_seed", int),
                   threads=number(cfg.get("threads"), "threads", int, optional=True))

    def module_kwargs(self, class_weights, camera: dict | None = None,
                      prior_heights=None) -> dict:
        """Keyword arguments of CDRModule (every one a saved hyperparameter)."""
        return {**self.module, "class_weights": [float(w) for w in class_weights],
                "camera": camera, "prior_heights": None if prior_heights is None
                else [float(h) for h in prior_heights]}


# ---------------------------------------------------------------------------------------------
# Settings that cannot be silently ignored

#: the nodes handed whole to a class (Hydra's `_target_`): their keys are its arguments
INSTANTIATED = ("trainer", "callbacks", "logger")


def _target_parameters(target: str) -> dict[str, object] | None:
    """Argument name -> type hint of a `_target_`'s constructor, or None when it takes any
    keyword (**kwargs) or cannot be inspected."""
    try:
        obj = get_object(target)
        params = inspect.signature(obj).parameters
    except (ImportError, AttributeError, TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return None
    try:
        hints = typing.get_type_hints(obj.__init__ if inspect.isclass(obj) else obj)
    except Exception:  # unresolvable annotations: names only
        hints = {}
    return {name: hints.get(name) for name in params}


def _numeric(hint) -> tuple[bool, bool]:
    """(the hint admits numbers only, it admits None too)."""
    args = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) \
        else (hint,)
    numbers = [a for a in args if a is not type(None)]
    return bool(numbers) and all(a in (int, float) for a in numbers), type(None) in args


def _target_nodes(cfg: DictConfig):
    """(config key, node) of every instantiated node: trainer, each callback and logger."""
    for name in INSTANTIATED:
        node = cfg.get(name)
        if isinstance(node, DictConfig) and "_target_" in node:
            yield name, node
        elif isinstance(node, DictConfig):
            for key, child in node.items():
                if isinstance(child, DictConfig) and "_target_" in child:
                    yield f"{name}.{key}", child


def check_instantiated(cfg: DictConfig) -> None:
    """Every key of the trainer, callback and logger nodes is an argument of its class, and a
    number where the class takes a number: one line naming the key otherwise (Lightning
    would fail deep inside, or take a word for a number)."""
    for prefix, node in _target_nodes(cfg):
        params = _target_parameters(node._target_)
        if params is None:
            continue
        for key, value in node.items():
            if key.startswith("_"):
                continue
            if key not in params:
                raise ConfigError(f"{prefix}.{key}: {node._target_} takes no such argument"
                                  f"{_did_you_mean(key, params)}")
            numeric, optional = _numeric(params[key])
            if numeric:
                number(value, f"{prefix}.{key}", optional=optional)


def _did_you_mean(key: str, known) -> str:
    near = difflib.get_close_matches(key, list(known), n=1, cutoff=0.6)
    return f" (did you mean {near[0]}?)" if near else ""


def _keys(node, prefix: str = "") -> list[str]:
    if isinstance(node, dict):
        return [k for key, value in node.items() for k in
                [f"{prefix}{key}", *_keys(value, f"{prefix}{key}.")]]
    return []


def check_added_keys(cfg: DictConfig, overrides: list[str]) -> None:
    """A key added with `+` (`+model.lrr=1e-3`) is refused unless code reads it: only the
    instantiated nodes (trainer, callbacks, logger) take keys their configs do not list,
    and only their classes' arguments (checked by `check_instantiated`). Config groups added
    with `+` (`+experiment=...`) are Hydra's own and pass."""
    conf = Path(PROJECT_ROOT) / "conf"
    added = [o.key_or_group for o in OverridesParser.create().parse_overrides(overrides)
             if o.type is OverrideType.ADD]
    known = [k for k in _keys(OmegaConf.to_container(cfg, resolve=False))
             if k not in added and not k.startswith("hydra.")]
    for key in added:
        if (conf / key.split("@")[0]).is_dir() or key.split(".")[0] in (*INSTANTIATED,
                                                                          "hydra"):
            continue
        raise ConfigError(f"+{key}: no part of cdr reads this key, so it would be ignored"
                          f"{_did_you_mean(key, known)}")


def check_job_overrides(cfg: DictConfig) -> None:
    """A `+key` no code reads stops the job (`check_added_keys`)."""
    if HydraConfig.initialized():
        check_added_keys(cfg, list(HydraConfig.get().overrides.task))


#: what `resume=` applies on top of the run's own config: settings that change how the run
#: goes on or where its caches and logs are, not what it computes (others are refused)
RESUME_SAFE = ("trainer.max_epochs", "threads", "datamodule.num_workers", "data.num_workers",
               "trainer.enable_progress_bar", "paths.cache_dir", "paths.log_dir")


def resume_overrides(overrides: list[str]) -> dict:
    """The overrides given beside `resume=` that it applies (key -> value); one line naming
    every other one, which it would not apply."""
    parsed = [o for o in OverridesParser.create().parse_overrides(overrides)
              if o.key_or_group != "resume"]
    refused = [o.input_line for o in parsed if o.key_or_group not in RESUME_SAFE
               or o.is_sweep_override() or o.type is not OverrideType.CHANGE]
    if refused:
        raise ConfigError(f"resume: a resumed run keeps its own config, so these overrides "
                          f"would be ignored: {' '.join(refused)} (on resume only "
                          f"{', '.join(RESUME_SAFE)} can change; start a new run for the "
                          "others)")
    return {o.key_or_group: o.value() for o in parsed}


def validate(cfg: DictConfig) -> RunSpec:
    """The job's RunSpec; raises ConfigError on the first bad setting."""
    return RunSpec.from_config(cfg)


def _opt_str(value) -> str | None:
    return None if value in (None, "") else str(value)
