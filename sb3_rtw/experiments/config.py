"""The schema of ``sb3-rtw train`` config files (``configs/*.yaml``), checked before anything runs.

Every key of a config, at any depth, is checked against :data:`TRAIN_SCHEMA`: an unknown or misspelt key, a value
of the wrong type or out of range, or a section given as a scalar (``eval: true``) is a :class:`ConfigError`, a
``ValueError`` whose message is one line naming the key (dotted: ``env.n_envs``) and what it allows. ``sb3-rtw
train`` prints that line and exits with status 2, before any scene is generated or any model is built.

The schema is this module's one table. To add a key, add one entry to the section it belongs to, e.g. in
``TRAIN_SCHEMA.fields["grpo"].fields``::

    "weight_decay": Value("float", low=0.0, doc="AdamW weight decay"),

or a new section ``"name": Section({...}, optional=True, doc=...)``; :func:`describe_schema` lists every key for the
docs. Three sections also accept the keyword arguments of what they configure, so new parameters need no entry
there: ``recipe`` (the recipe function's parameters, values checked by building the recipe), ``grpo`` (``GRPO``'s
constructor: its checks run on a model built at once) and ``policy_kwargs`` (the planner's policy class).
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import math
import os
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from sb3_rtw.grpo_params import LOSS_TYPES

#: keys of a recipe function, GRPO or a policy that a config must not set (the command sets them)
_RESERVED = {"self", "policy", "env", "observation_space", "action_space", "lr_schedule", "tensorboard_log", "verbose"}
_RESERVED |= {"seed", "device", "policy_kwargs", "_init_setup_model", "kwargs"}
_KINDS = {"int": "an integer", "float": "a number", "str": "a string", "bool": "true or false", "list": "a list"}


class ConfigError(ValueError):
    """A mistake in a config: ``key`` is the dotted key, ``str(error)`` one line naming it and what it allows.

    :param key: the dotted key (``"env.n_envs"``), or ``""`` for the whole file
    :param message: what is wrong and what is allowed
    :param source: the file the config came from, if any
    """

    def __init__(self, key: str, message: str, source: str | None = None):
        self.key = key
        self.message = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{key + ': ' if key else ''}{message}")


@dataclasses.dataclass(frozen=True)
class Value:
    """A leaf of the schema.

    :param kind: ``"int"``, ``"float"``, ``"str"``, ``"bool"`` or ``"list"``
    :param default: the value when the key is omitted (None: omitted means unset)
    :param choices: the allowed values (a callable of the whole config returning them, for choices that depend on it)
    :param low: the smallest allowed value (numbers), or None
    :param high: the largest allowed value (numbers; a callable of the whole config), or None
    :param low_open: whether ``low`` itself is excluded
    :param nullable: whether ``null`` is allowed
    :param doc: one line for :func:`describe_schema`
    """

    kind: str
    default: Any = None
    choices: tuple | Callable[[Mapping[str, Any]], tuple] | None = None
    low: float | None = None
    high: float | Callable[[Mapping[str, Any]], float] | None = None
    low_open: bool = False
    nullable: bool = False
    doc: str = ""

    def describe(self, root: Mapping[str, Any]) -> str:
        """What the value must be, as an error message says it."""
        choices = self.choices(root) if callable(self.choices) else self.choices
        if choices is not None:
            text = "one of " + ", ".join(repr(c) for c in choices)
        else:
            text = _KINDS[self.kind]
            high = self.high(root) if callable(self.high) else self.high
            if self.kind in ("int", "float") and (self.low is not None or high is not None):
                if self.low is not None and high is not None:
                    text += f" in {'(' if self.low_open else '['}{_num(self.low)}, {_num(high)}]"
                elif self.low is not None:
                    text += f" {'>' if self.low_open else '>='} {_num(self.low)}"
                else:
                    text += f" <= {_num(high)}"
        return text + (" or null" if self.nullable else "")

    def check(self, key: str, value: Any, root: Mapping[str, Any]) -> Any:
        """The value, converted (YAML reads ``1e-5`` as a string: a number is expected here), or a ConfigError."""
        if value is None:
            if self.nullable:
                return None
            raise ConfigError(key, f"must be {self.describe(root)}, got null")
        out = value
        if self.kind == "int":
            if isinstance(value, float) and value.is_integer():
                out = int(value)
            if isinstance(out, bool) or not isinstance(out, int):
                raise ConfigError(key, f"must be {self.describe(root)}, got {value!r}")
        elif self.kind == "float":
            if isinstance(value, str):
                try:
                    out = float(value)
                except ValueError:
                    out = value
            if isinstance(out, bool) or not isinstance(out, (int, float)) or not math.isfinite(out):
                raise ConfigError(key, f"must be {self.describe(root)}, got {value!r}")
            out = float(out)
        elif self.kind == "str" and not isinstance(value, str):
            raise ConfigError(key, f"must be {self.describe(root)}, got {value!r}")
        elif self.kind == "bool" and not isinstance(value, bool):
            raise ConfigError(key, f"must be {self.describe(root)}, got {value!r}")
        elif self.kind == "list" and not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"must be {self.describe(root)}, got {value!r}")
        choices = self.choices(root) if callable(self.choices) else self.choices
        if choices is not None and out not in choices:
            raise ConfigError(key, f"must be {self.describe(root)}, got {value!r}")
        if self.kind in ("int", "float"):
            high = self.high(root) if callable(self.high) else self.high
            too_low = self.low is not None and (out <= self.low if self.low_open else out < self.low)
            if too_low or (high is not None and out > high):
                raise ConfigError(key, f"must be {self.describe(root)}, got {value!r}")
        return out


@dataclasses.dataclass(frozen=True)
class Section:
    """A mapping of the schema.

    :param fields: its keys
    :param optional: whether it may be omitted or ``null`` (then what it configures is skipped)
    :param extra_keys: a callable of the whole config returning further allowed keys, passed through unchecked
        (the parameters of the function the section configures)
    :param hints: messages for keys that are not allowed but mean something elsewhere (e.g. TRL's names)
    :param doc: one line for :func:`describe_schema`
    """

    fields: Mapping[str, Value | Section]
    optional: bool = False
    extra_keys: Callable[[Mapping[str, Any]], Iterable[str]] | None = None
    hints: Mapping[str, str] | None = None
    doc: str = ""

    def check(self, key: str, value: Any, root: Mapping[str, Any]) -> dict[str, Any] | None:
        if value is None and self.optional:
            return None
        if not isinstance(value, Mapping):
            what = f"a mapping with the keys {', '.join(self.allowed(root))}" + (" (or omitted)" if self.optional else "")
            raise ConfigError(key, f"must be {what}, got {value!r}")
        allowed = self.allowed(root)
        out: dict[str, Any] = {}
        for name, item in value.items():
            path = f"{key}.{name}" if key else str(name)
            if name not in allowed:
                raise ConfigError(path, self._unknown(str(name), allowed))
            field = self.fields.get(name)
            out[name] = item if field is None else field.check(path, item, root)
        for name, field in self.fields.items():
            if name not in out and isinstance(field, Value) and field.default is not None:
                out[name] = field.default
        return out

    def allowed(self, root: Mapping[str, Any]) -> list[str]:
        extra = set(self.extra_keys(root)) if self.extra_keys is not None else set()
        return sorted(set(self.fields) | extra)

    def _unknown(self, name: str, allowed: list[str]) -> str:
        hint = (self.hints or {}).get(name)
        hint = f" ({hint})" if hint is not None else did_you_mean(name, allowed)
        return f"unknown key{hint}; allowed: {', '.join(allowed)}"


def did_you_mean(value: Any, allowed: Iterable[str], cutoff: float = 0.6) -> str:
    """``" (did you mean 'x'?)"`` for the allowed name closest to a mistyped ``value``, or ``""`` when none is close."""
    close = difflib.get_close_matches(str(value), list(allowed), n=1, cutoff=cutoff)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


# ------------------------------------------------------------------------------------------------ the schema
def _planners(_: Mapping[str, Any] | None = None) -> tuple[str, ...]:
    from sb3_rtw.experiments.common import PLANNERS

    return tuple(sorted(PLANNERS))


def _suites(_: Mapping[str, Any] | None = None) -> tuple[str, ...]:
    import rtw_drive

    return tuple(rtw_drive.SUITES)


def _suite_size(suite: str) -> int:
    import rtw_drive

    return int(rtw_drive.SUITES[suite])


def _recipes(_: Mapping[str, Any] | None = None) -> tuple[str, ...]:
    from sb3_rtw.recipes import RECIPES

    return tuple(sorted(RECIPES))


def _parameters(fn: Any) -> list[str]:
    return [name for name in inspect.signature(fn).parameters if name not in _RESERVED and not name.startswith("_")]


def _recipe_keys(root: Mapping[str, Any]) -> list[str]:
    from sb3_rtw.recipes import RECIPES

    name = root.get("_recipe_name") or (root.get("recipe") or {}).get("name")
    if name not in RECIPES:
        return []
    # every parameter of a recipe function is a recipe setting (lr_schedule too: reserved only for policies)
    return [p for p in inspect.signature(RECIPES[name]).parameters if not p.startswith("_")]


def _policy_keys(root: Mapping[str, Any]) -> list[str]:
    from sb3_rtw.experiments.common import PLANNERS
    from sb3_rtw.policies import POLICY_ALIASES

    planner = root.get("planner", "gaussian")
    policy = POLICY_ALIASES.get(PLANNERS.get(planner, ""))
    return _parameters(policy.__init__) if policy is not None else []


def _grpo_keys(_: Mapping[str, Any]) -> list[str]:
    from sb3_rtw.grpo import GRPO

    return _parameters(GRPO.__init__)


def _grpo_hints() -> dict[str, str]:
    from sb3_rtw.grpo import FOREIGN_NAMES

    return dict(FOREIGN_NAMES)


def _eval_high(root: Mapping[str, Any]) -> float:
    suite = (root.get("eval") or {}).get("suite", "navtest") if isinstance(root.get("eval"), Mapping) else "navtest"
    return float(_suite_size(suite)) if suite in _suites() else math.inf


_POSITIVE = {"low": 0.0, "low_open": True}

TRAIN_SCHEMA = Section(
    {
        "planner": Value("str", default="gaussian", choices=_planners, doc="planner head"),
        "seed": Value("int", default=0, low=0, doc="seed of the model, SFT and GRPO's epoch order"),
        "out": Value("str", doc="output folder (default runs/<recipe>)"),
        "threads": Value("int", low=1, doc="torch threads (default: torch's own; 1 makes runs repeat across machines)"),
        "device": Value("str", default="auto", doc="torch device: auto, cpu, cuda, cuda:1, ..."),
        "checkpoint_every": Value("int", low=1, nullable=True, doc="save <out>/checkpoint.zip every N timesteps"),
        "scenes": Value(
            "str",
            nullable=True,
            doc="NAVSIM metric caches to train on (cache root, metadata CSV or pickle; docs/navsim.md) instead of the "
            "generated train split; env.scenes and sft.scenes then count these scenes",
        ),
        "env": Section(
            {
                "n_envs": Value(
                    "int",
                    low=1,
                    nullable=True,
                    doc="DrivingVecEnv sub-envs (default: grpo.batch_size x grpo.group_size, a rollout scored in one call)",
                ),
                "scenes": Value(
                    "int", low=1, high=lambda root: float(_suite_size("train")), doc="train scenes one stage epoch iterates"
                ),
            },
            optional=True,
            doc="the training env",
        ),
        "sft": Section(
            {
                "scenes": Value("int", low=20, high=lambda root: float(_suite_size("train")), doc="train scenes cloned"),
                "epochs": Value("int", low=1, doc="SFT passes over the demonstrations"),
                "batch_size": Value("int", low=1, doc="SFT minibatch size"),
                "learning_rate": Value("float", **_POSITIVE, doc="SFT Adam learning rate"),
            },
            optional=True,
            doc="behaviour cloning before the recipe (omit to skip)",
        ),
        "init": Value(
            "str",
            nullable=True,
            doc="a model zip whose policy weights start a fresh schedule instead of SFT (they are the first stage's KL "
            "reference; its planner must be this planner; --resume DIR continues a run)",
        ),
        "recipe": Section(
            {"name": Value("str", choices=_recipes, doc="recipe name (or --recipe)")},
            optional=True,
            extra_keys=_recipe_keys,
            doc="the recipe and its keyword arguments (sb3_rtw.recipes)",
        ),
        "grpo": Section(
            {
                "learning_rate": Value("float", **_POSITIVE),
                "group_size": Value("int", low=2),
                "batch_size": Value("int", low=1),
                "n_epochs": Value("int", low=1),
                "minibatch_size": Value("int", low=1, nullable=True),
                "clip_range": Value("float", **_POSITIVE),
                "clip_range_high": Value("float", **_POSITIVE, nullable=True),
                "beta": Value("float", low=0.0),
                "loss_type": Value("str", choices=LOSS_TYPES),
                "scale_rewards": Value("str", choices=("group", "batch", "none")),
                "advantage_eps": Value("float", low=0.0),
                "max_grad_norm": Value("float", **_POSITIVE, nullable=True),
                "kl_estimator": Value("str", choices=("k3", "exact")),
                "ent_coef": Value("float", low=0.0),
                "replay": Value("str", choices=("auto", "seed", "clone")),
                "stats_window_size": Value("int", low=1),
            },
            optional=True,
            extra_keys=_grpo_keys,
            hints=None,  # filled below (FOREIGN_NAMES needs sb3_rtw.grpo)
            doc="sb3_rtw.GRPO keyword arguments",
        ),
        "policy_kwargs": Section({}, optional=True, extra_keys=_policy_keys, doc="the planner's policy keyword arguments"),
        "eval": Section(
            {
                "suite": Value("str", default="navtest", choices=_suites, doc="rtw_drive suite"),
                "n_scenes": Value("int", low=1, high=_eval_high, nullable=True, doc="first N scenes (null: all)"),
            },
            optional=True,
            doc="the NAVSIM-format table at the end (omit to skip)",
        ),
    },
    doc="sb3-rtw train",
)


def _with_hints(schema: Section) -> Section:
    fields = dict(schema.fields)
    fields["grpo"] = dataclasses.replace(fields["grpo"], hints=_grpo_hints())  # type: ignore[arg-type]
    return dataclasses.replace(schema, fields=fields)


def validate_train_config(
    config: Any, recipe: str | None = None, source: str | None = None, check_values: bool = True
) -> dict[str, Any]:
    """Check a ``sb3-rtw train`` config against :data:`TRAIN_SCHEMA`; return it with defaults filled in.

    :param config: the parsed config (a mapping)
    :param recipe: the recipe name given on the command line (``--recipe``), which wins over ``recipe.name``
    :param source: the file it came from (named in the error)
    :param check_values: also build the recipe (its values' checks) and check that ``init`` exists
    :return: the config, values converted, ``recipe.name`` set and the section defaults filled in
    :raises ConfigError: naming the first wrong key and what it allows
    """
    if config is None:
        config = {}
    if not isinstance(config, Mapping):
        raise ConfigError("", f"must hold a mapping of keys ({', '.join(TRAIN_SCHEMA.allowed({}))}), got {config!r}", source)
    if recipe is not None and recipe not in _recipes():
        raise ConfigError("--recipe", f"must be one of {', '.join(repr(r) for r in _recipes())}, got {recipe!r}", source)
    section = config.get("recipe")
    if isinstance(section, Mapping) and "name" in section and section["name"] not in _recipes():
        raise ConfigError(
            "recipe.name", f"must be one of {', '.join(repr(r) for r in _recipes())}, got {section['name']!r}", source
        )
    name = recipe or (section.get("name") if isinstance(section, Mapping) else None)
    if name is None:
        raise ConfigError("recipe.name", f"give --recipe NAME or recipe.name, one of {', '.join(_recipes())}", source)
    context = {**config, "_recipe_name": name}  # what the keys and ranges that depend on other keys read
    try:
        checked = _with_hints(TRAIN_SCHEMA).check("", dict(config), context) or {}
    except ConfigError as error:
        raise ConfigError(error.key, error.message, source) from None
    _refuse_empty(config, source)  # after the schema: a misspelt key is named as such
    checked["recipe"] = {**(checked.get("recipe") or {}), "name": name}
    if check_values:
        _check_values(checked, source)
    return checked


#: the keys that say what a run trains (a config with none of them, or only a recipe name, is refused)
TRAINING_KEYS = ("sft", "init", "env", "grpo", "policy_kwargs", "eval")


def _refuse_empty(config: Mapping[str, Any], source: str | None) -> None:
    """An empty config, or one that sets nothing about what to train, is a mistake, not GRPO's defaults on a random
    policy for minutes with no SFT and no table."""
    recipe = config.get("recipe")
    recipe_settings = [k for k in recipe if k != "name"] if isinstance(recipe, Mapping) else []
    if any(config.get(key) is not None for key in TRAINING_KEYS) or recipe_settings:
        return
    what = "is empty" if not config else f"sets only {', '.join(sorted(map(str, config)))}"
    raise ConfigError(
        "",
        f"the config {what}: it would train GRPO's defaults from a random policy on the whole train split, with no "
        f"SFT and no table; set at least one of {', '.join(TRAINING_KEYS)} or the recipe's settings "
        "(start from configs/run_then_walk.yaml, or configs/quick.yaml for a smoke test)",
        source,
    )


def _check_values(config: Mapping[str, Any], source: str | None) -> None:
    """What the schema cannot say: the recipe's own argument checks, an ``init`` file that exists."""
    from sb3_rtw.recipes import get_recipe

    kwargs = {k: v for k, v in config["recipe"].items() if k != "name"}
    try:
        get_recipe(config["recipe"]["name"], **kwargs)
    except (ValueError, TypeError) as error:
        raise ConfigError("recipe", str(error), source) from None
    try:
        check_device(config.get("device", "auto"))
    except ConfigError as error:
        raise ConfigError(error.key, error.message, source) from None
    init = config.get("init")
    if init:
        if not os.path.exists(init):
            raise ConfigError("init", f"no such file {init!r}", source)
        if config.get("sft"):
            raise ConfigError(
                "init", "starts from a saved model instead of SFT: give init or the sft section, not both", source
            )
        from sb3_rtw.experiments.checkpoints import policy_name, zip_planner
        from sb3_rtw.experiments.evaluation import check_planner_zip

        try:
            data = check_planner_zip(init, "init")
        except ConfigError as error:
            raise ConfigError(error.key, error.message, source) from None
        planner = zip_planner(data)
        if planner != config["planner"]:
            raise ConfigError(
                "init",
                f"{init!r} holds the {planner} head ({policy_name(data)}) but planner is {config['planner']!r}: "
                f"set planner: {planner}",
                source,
            )


def check_device(device: str, key: str = "device") -> str:
    """``device`` if it is ``auto`` or a device string torch reads (``cpu``, ``cuda``, ``cuda:1``, ``mps``, ...),
    else a one-line :class:`ConfigError` naming ``key`` (a typo such as ``cdua`` is otherwise torch's traceback)."""
    import torch as th

    if device == "auto":
        return device
    try:
        th.device(device)
    except (RuntimeError, TypeError, ValueError):
        hint = did_you_mean(device, ["auto", "cpu", "cuda", "mps"], cutoff=0.5)
        raise ConfigError(key, f"must be auto or a torch device (cpu, cuda, cuda:1, mps, ...), got {device!r}{hint}") from None
    return device


def load_train_config(path: str, recipe: str | None = None) -> dict[str, Any]:
    """Read a YAML config of ``sb3-rtw train`` and check it (:func:`validate_train_config`).

    :raises FileNotFoundError: when ``path`` does not exist
    :raises ConfigError: for unreadable YAML or a config the schema refuses
    """
    import yaml

    if not os.path.exists(path):
        raise FileNotFoundError(f"--config: no such file {path!r}")
    with open(path) as f:
        try:
            config = yaml.safe_load(f)
        except yaml.YAMLError as error:
            mark = getattr(error, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise ConfigError("", f"not valid YAML{where}: {getattr(error, 'problem', error)}", path) from None
    return validate_train_config(config, recipe=recipe, source=path)


def describe_schema(section: Section = TRAIN_SCHEMA, prefix: str = "") -> list[str]:
    """One line per key of the schema (``key: what it must be; doc``), for the docs and ``--help``."""
    lines = []
    for name, field in section.fields.items():
        key = f"{prefix}{name}"
        if isinstance(field, Section):
            extra = " (also: the keyword arguments of what it configures)" if field.extra_keys is not None else ""
            lines.append(f"{key}: a section{' (optional)' if field.optional else ''}; {field.doc}{extra}")
            lines.extend(describe_schema(field, prefix=f"{key}."))
        else:
            try:
                what = field.describe({})
            except (KeyError, TypeError):
                what = _KINDS[field.kind]
            lines.append(f"{key}: {what}{f'; {field.doc}' if field.doc else ''}")
    return lines


__all__ = [
    "TRAIN_SCHEMA",
    "ConfigError",
    "Section",
    "Value",
    "check_device",
    "describe_schema",
    "did_you_mean",
    "load_train_config",
    "validate_train_config",
]
