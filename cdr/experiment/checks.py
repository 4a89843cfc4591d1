"""Settings that cannot be silently ignored: the keys handed whole to a class (trainer,
callbacks, loggers) must be its arguments, a `+key` no code reads is refused, and `resume=`
applies only the overrides that change how a run goes on."""

from __future__ import annotations

import difflib
import inspect
import types
import typing
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import OverrideType
from hydra.utils import get_object
from omegaconf import DictConfig, OmegaConf

from cdr import PROJECT_ROOT
from cdr.errors import ConfigError, check_choice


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


def choice(value, key: str, allowed) -> str:
    """`cdr.errors.check_choice` as a ConfigError (a setting of the command line)."""
    try:
        return check_choice(key, value, allowed)
    except ValueError as err:
        raise ConfigError(str(err)) from None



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
