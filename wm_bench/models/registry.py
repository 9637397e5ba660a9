"""Model registry: a name -> class path table, and `build_predictor` for a model config.

A model config (one yaml per model under conf/model/) is a mapping with
  - ``name``: the registry name, or any run name for a model of your own;
  - ``_target_`` (optional): ``package.module.Class`` (or ``package.module:Class``); when absent the
    registry entry of ``name`` is used. Any class that satisfies the `Predictor` protocol plugs in
    this way (``python train.py model=custom model._target_=my_pkg.MyPredictor``);
  - the meta keys of `META_KEYS` (read by the training module, never passed to the class);
  - the context keys of `CONTEXT_KEYS` (frame_dt, obs_len, fut_len: the data's time base, which
    `build_predictor`'s arguments override), passed to constructors that take them;
  - everything else: constructor keywords. A key the constructor does not take is an error
    (`UnknownModelKey`, naming the key and the keys allowed), so a typo in a yaml or a ``+model.k=6``
    for a model without ``k`` cannot be dropped silently. Exceptions (docs/models.md): the context
    keys; ``model._target_=X`` over another registered model's config, where the keys of that model's
    own constructor that X does not take are dropped with a warning; and `RETIRED_KEYS`, removed keys
    that old checkpoints still hold, dropped with a warning.

Classes are imported only when built, so importing the registry costs nothing.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
import warnings
from collections.abc import Mapping
from typing import Any

from wm_bench.errors import ValidationError

MODELS: dict[str, str] = {
    "cv": "wm_bench.models.cv:ConstantVelocity",
    "ca": "wm_bench.models.ca:ConstantAcceleration",
    "knn": "wm_bench.models.knn:KNearestNeighbors",
    "sknn": "wm_bench.models.knn:SocialKNN",
    "lstm": "wm_bench.models.lstm:LSTMPredictor",
    "slstm": "wm_bench.models.slstm:SocialLSTM",
    "slstm_features": "wm_bench.models.slstm:SocialFeaturesLSTM",
    "hivt": "wm_bench.models.hivt:HiVT",  # conf/model: hivt64, hivt128 (published sizes), hivt_tiny
    "lanegcn": "wm_bench.models.lanegcn:LaneGCN",  # conf/model: lanegcn (published size), lanegcn_tiny
    "home": "wm_bench.models.home:HOME",  # conf/model: home (the paper's design, our widths), home_small, home_tiny
    "dsp": "wm_bench.models.dsp:DSP",  # conf/model: dsp (published size), dsp_tiny
    # The simulator's GAMMA as a predictor: named by path only (models never import closedloop).
    "gamma": "wm_bench.closedloop.gamma_predictor:GammaPredictor",
}
META_KEYS = ("name", "_target_", "sample", "optim", "batch_size")
CONTEXT_KEYS = ("frame_dt", "obs_len", "fut_len")
# Keys removed from the model configs that checkpoints and stored configs written before still hold:
# key -> (the registry models it belonged to, why it is gone). Dropped with a warning, never passed.
RETIRED_KEYS: dict[str, tuple[tuple[str, ...], str]] = {
    "index_dims": (("knn", "sknn"), "it was never read: the index is sized at fit time for target_recall"),
}
KINDS = ("analytic", "fitted", "learned")
_EXCEPTIONS = ("every model accepts the context keys (passed only to constructors that take them), and "
               "model._target_=<class> over another registered model's config drops that model's own keys "
               "with a warning (docs/models.md)")


class UnknownModelKey(ValidationError, ValueError):
    """A model config key that the model's constructor does not take (the message names the key,
    the model and the keys allowed). A `ValidationError`, and a ValueError like the registry's
    other errors."""

    def __init__(self, problem: str, *, keys: list[str] | None = None, allowed: list[str] | None = None,
                 expected: str | None = None) -> None:  # defaults: an unpickled copy (a worker's) is rebuilt
        self.keys, self.allowed = list(keys or ()), list(allowed or ())  # from its message alone
        super().__init__(problem, field=self.keys[0] if len(self.keys) == 1 else None, expected=expected)

    def _format(self) -> str:  # the field is a config key, not a table column
        msg = self.problem
        return msg + f" (expected {self.expected})" if self.expected is not None else msg


def register_model(name: str, target: str | type) -> None:
    """Add (or replace) a registry entry; `target` is a class or its import path."""
    MODELS[name] = target if isinstance(target, str) else f"{target.__module__}:{target.__qualname__}"


def model_names() -> list[str]:
    return list(MODELS)


def import_class(path: str) -> type:
    """``pkg.mod:Class`` or ``pkg.mod.Class`` -> the class."""
    module, sep, attr = path.partition(":")
    if not sep:
        module, _, attr = path.rpartition(".")
    if not module:
        raise ValueError(f"model target {path!r} is not 'package.module.Class'")
    try:
        obj: Any = importlib.import_module(module)
    except ModuleNotFoundError as e:
        raise ValueError(f"model target {path!r}: cannot import {module!r} ({e})") from e
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"model target {path!r}: {module!r} has no {attr!r}")
        obj = getattr(obj, part)
    return obj


def target_of(cfg: Mapping[str, Any]) -> str:
    """The class path a model config builds: its ``_target_``, else the registry entry of its name."""
    target = cfg.get("_target_")
    if target:
        return str(target)
    name = cfg.get("name")
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}: registered {model_names()}, or give model._target_")
    return MODELS[name]


def _dotted(target: str) -> str:
    return str(target).replace(":", ".")


def run_name(name: str | None, target: str | None = None) -> str:
    """The name a model's runs are filed under (outputs/train/<name>/): the config's ``name``, unless
    ``_target_`` replaces the registered class of that name (``model._target_=my_pkg.MyPredictor``
    on top of a registry model), then the class name in lower case. Never imports the class."""
    if target and (not name or (name in MODELS and _dotted(MODELS[name]) != _dotted(target))):
        return _dotted(target).rsplit(".", 1)[-1].lower()
    if not name:
        raise ValueError("a model config needs a name or a _target_")
    return str(name)


def model_name(cfg: Mapping[str, Any]) -> str:
    """`run_name` of a model config."""
    return run_name(cfg.get("name"), cfg.get("_target_"))


def register_resolvers() -> None:
    """``${wm_run_name:${model.name},${oc.select:model._target_,''}}`` for Hydra run folders."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("wm_run_name"):
        OmegaConf.register_new_resolver("wm_run_name", lambda name, target="": run_name(name, target or None))


def constructor_keys(cls: type) -> set[str] | None:
    """The keyword names `cls`'s constructor takes; None when it takes ``**kwargs`` (or has no
    signature), so that its keys cannot be checked here."""
    try:
        params = inspect.signature(cls).parameters.values()
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params):
        return None
    return {p.name for p in params if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)}


def replaced_model(cfg: Mapping[str, Any]) -> str | None:
    """The registry name whose class ``_target_`` replaces (``model._target_=X`` over that model's
    config), else None; the same test as `run_name`'s."""
    name, target = cfg.get("name"), cfg.get("_target_")
    if target and name in MODELS and _dotted(MODELS[name]) != _dotted(str(target)):
        return str(name)
    return None


def _unknown_key_error(keys: list[str], cfg: Mapping[str, Any], target: str, names: set[str],
                       other: str | None) -> UnknownModelKey:
    own = sorted(names - set(CONTEXT_KEYS))
    shown = []
    for k in keys:
        close = difflib.get_close_matches(k, [*own, *META_KEYS, *CONTEXT_KEYS], n=1)
        shown.append(f"{k!r} (did you mean {close[0]!r}?)" if close else repr(k))
    problem = (f"model {model_name(cfg)!r} ({_dotted(target)}) does not take the config key"
               f"{'s' if len(keys) > 1 else ''} {', '.join(shown)}")
    if other is not None:
        problem += (f"; {'they are not keys' if len(keys) > 1 else 'it is not a key'} of {other!r} either (the "
                    f"model whose config model._target_ overrides), so {'they are' if len(keys) > 1 else 'it is'} "
                    f"not dropped")
    expected = (f"one of its constructor's keys [{', '.join(own)}], the meta keys [{', '.join(META_KEYS)}] or the "
                f"context keys [{', '.join(CONTEXT_KEYS)}]; unknown keys are an error, except that " + _EXCEPTIONS)
    return UnknownModelKey(problem, keys=keys, allowed=[*own, *META_KEYS, *CONTEXT_KEYS], expected=expected)


def _constructor_kwargs(cfg: Mapping[str, Any], target: str, cls: type) -> dict[str, Any]:
    """The config's constructor keywords for `cls` (no meta or context keys), after the checks of
    the module doc: unknown keys raise `UnknownModelKey`, the documented exceptions are dropped
    with a warning."""
    kwargs = {k: v for k, v in cfg.items() if k not in META_KEYS and k not in CONTEXT_KEYS}
    names = constructor_keys(cls)
    if names is None:  # **kwargs: the class checks its keywords itself
        return kwargs
    unknown = [k for k in kwargs if k not in names]
    if not unknown:
        return kwargs
    # model._target_=X over another model's config: that model's own keys are dropped (documented)
    other = replaced_model(cfg)
    dropped: list[str] = []
    if other is not None:
        theirs = constructor_keys(import_class(MODELS[other]))  # None: it takes **kwargs, any key may be its
        dropped = [k for k in unknown if theirs is None or k in theirs]
    retired = [k for k in unknown if k not in dropped and k in RETIRED_KEYS
               and any(_dotted(MODELS.get(m, "")) == _dotted(target) for m in RETIRED_KEYS[k][0])]
    bad = [k for k in unknown if k not in dropped and k not in retired]
    if bad:
        raise _unknown_key_error(bad, cfg, target, names, other)
    if dropped:
        warnings.warn(f"model {_dotted(target)}: ignoring config keys {dropped} of the {other!r} config that its "
                      f"constructor does not take (model._target_ replaces the class of {other!r})", stacklevel=3)
    for k in retired:
        warnings.warn(f"model {_dotted(target)}: ignoring the retired config key {k!r} ({RETIRED_KEYS[k][1]}; "
                      f"configs and checkpoints written before its removal still hold it)", stacklevel=3)
    return {k: v for k, v in kwargs.items() if k in names}


def build_predictor(cfg: Mapping[str, Any], frame_dt: float | None = None, obs_len: int | None = None,
                    fut_len: int | None = None) -> Any:
    """Instantiate the model of a config.

    Args:
        cfg: the model config (a dict or DictConfig, see the module doc).
        frame_dt, obs_len, fut_len: the time base (from the data or a checkpoint). They override the
            config's context keys and are passed only to constructors that accept them (else set as
            attributes of the model when it has none).

    Raises:
        UnknownModelKey: a config key that is not a constructor keyword, a meta key or a context key
            (the message names it and the keys allowed). ``model._target_=X`` over another registered
            model's config drops, with a warning, the keys of that model's constructor X does not take.
    """
    cfg = _plain(cfg)
    target = target_of(cfg)
    cls = import_class(target)
    kwargs = _constructor_kwargs(cfg, target, cls)
    context = {k: cfg[k] for k in CONTEXT_KEYS if cfg.get(k) is not None}
    context.update({k: v for k, v in zip(CONTEXT_KEYS, (frame_dt, obs_len, fut_len)) if v is not None})
    names = constructor_keys(cls)
    kwargs.update({k: v for k, v in context.items() if names is None or k in names})
    from hydra.utils import instantiate

    model = instantiate({"_target_": f"{cls.__module__}.{cls.__qualname__}", **kwargs}, _convert_="all")
    for k, v in context.items():
        if not hasattr(model, k):
            setattr(model, k, v)
    return model


def model_kind(model: Any) -> str:
    """"analytic", "fitted" or "learned"; a bare `Predictor` without the trainable interface is analytic."""
    kind = getattr(model, "kind", None)
    if kind is None:
        return "analytic"
    if kind not in KINDS:
        raise ValueError(f"model {getattr(model, 'name', model)!r} has kind {kind!r}, expected one of {KINDS}")
    return str(kind)


def _plain(cfg: Mapping[str, Any]) -> dict[str, Any]:
    try:
        from omegaconf import DictConfig, OmegaConf

        if isinstance(cfg, DictConfig):
            return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    except ImportError:  # pragma: no cover - omegaconf comes with hydra
        pass
    return dict(cfg)
