"""Config presets: where the YAML files live, how they override config dataclasses.

Owns: `config_dir` (``$UGNA_CONFIG_DIR`` else ``ugna/configs``, shipped as package data), `preset_path` / `list_presets`
for one kind of preset (``world``, ``renderers``, ``backbones``...), strict YAML loading, the
conversion between config dataclasses and plain data (`build_config`, `config_to_plain`,
`field_docs`), and the `Range` of each numeric field a config class declares (checked by
`build_config`, shown by ``--help``). A preset is a *small override*: every default lives once, on its dataclass field.
Does not own: any particular config class.
"""
from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import os
import textwrap
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

from ugna.errors import UgnaError

CONFIG_ENV = "UGNA_CONFIG_DIR"
T = TypeVar("T")


def config_dir() -> Path:
    """The presets folder: ``$UGNA_CONFIG_DIR`` if set, else the package's own ``configs/``
    (package data, so a non-editable install finds it too)."""
    env = os.environ.get(CONFIG_ENV)
    path = Path(env) if env else Path(__file__).resolve().parent / "configs"
    if not path.is_dir():
        raise UgnaError(f"config folder {path} does not exist; set {CONFIG_ENV} to the folder "
                        "that holds the YAML presets")
    return path


def list_presets(kind: str) -> list[str]:
    """Preset names of one kind (the ``*.yaml`` stems in ``config_dir()/kind``), sorted."""
    folder = config_dir() / kind
    return sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []


def preset_path(kind: str, name: str) -> Path:
    """Path of preset `name` of `kind`; a path to an existing YAML file is accepted as is."""
    if name.endswith((".yaml", ".yml")) and Path(name).is_file():
        return Path(name)
    path = config_dir() / kind / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(list_presets(kind)) or "none"
        raise UgnaError(f"unknown {kind} preset {name!r}; known: {known} (in {path.parent})")
    return path


def load_yaml(path: str | Path) -> dict:
    """A YAML mapping via ``yaml.safe_load`` (an empty file is ``{}``); errors name the file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as e:
        raise UgnaError(f"{path}: cannot read YAML ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise UgnaError(f"{path}: cannot read YAML (not UTF-8 text)") from None
    except yaml.YAMLError as e:  # PyYAML's own text spans several lines
        mark = getattr(e, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or type(e).__name__
        raise UgnaError(f"{path}{line}: not valid YAML ({problem})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise UgnaError(f"{path}: expected a mapping of config keys, got {type(data).__name__}")
    return data


def load_preset(cls: type[T], kind: str, name: str = "default", component: str | None = None,
                overrides: dict | None = None) -> T:
    """``cls()`` with preset `name` of `kind` applied, then `overrides` (e.g. from the CLI).

    Without `component` the preset is its own file, ``config_dir()/kind/<name>.yaml``. With it
    (one file per component, e.g. ``renderers/<component>.yaml``) the file maps preset names to
    overrides; a missing file or a missing ``default`` entry means the dataclass defaults.
    """
    if component is None:
        path = preset_path(kind, name)
        data, source = load_yaml(path), str(path)
    else:
        data, source = component_preset(kind, component, name)
    cfg = build_config(cls, data, source=source)
    return apply_overrides(cfg, overrides or {}, "overrides")


def component_presets(kind: str, component: str) -> list[str]:
    """Preset names in ``config_dir()/kind/<component>.yaml`` (``default`` always)."""
    path = config_dir() / kind / f"{component}.yaml"
    return sorted({"default", *(load_yaml(path) if path.is_file() else {})})


def component_preset(kind: str, component: str, name: str) -> tuple[dict, str]:
    """(overrides, source) of preset `name` in ``config_dir()/kind/<component>.yaml``; a
    missing file or ``default`` entry is no override; another unknown name lists the known."""
    path = config_dir() / kind / f"{component}.yaml"
    presets = load_yaml(path) if path.is_file() else {}
    if name not in presets:
        if name == "default":
            return {}, str(path)
        known = ", ".join(sorted({"default", *presets})) or "default"
        raise UgnaError(f"{path}: unknown {component} preset {name!r}; known: {known}")
    data = presets[name] or {}
    if not isinstance(data, dict):
        raise UgnaError(f"{path}: preset {name!r} must be a mapping of config keys")
    return data, f"{path} [{name}]"


def require(ok: bool, message: str, family: str = "config") -> None:
    """The one validation helper of every config family's ``validate()``: refuse with
    ``<family>: <message>`` (an `UgnaError`, one line) unless `ok`."""
    if not ok:
        raise UgnaError(f"{family}: {message}")


@dataclass(frozen=True)
class Range:
    """The values a numeric config field admits (every element, for a tuple field); always
    finite. A config class lists its ranges in ``RANGES: ClassVar[dict[str, Range]]``;
    `build_config` checks the fields it sets against them, and ``--help`` shows them."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    """True: `low` itself is refused (``> low``)."""
    high_open: bool = False
    """True: `high` itself is refused (``< high``)."""
    odd: bool = False
    """True: only odd integers (window sides with a centre pixel)."""
    zero: bool = False
    """True: 0 is admitted besides the range (the field's "off" value)."""

    def admits(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.zero and value == 0:
            return True
        if self.odd and value % 2 != 1:
            return False
        if self.low is not None and (value <= self.low if self.low_open else value < self.low):
            return False
        return self.high is None or (value < self.high if self.high_open else value <= self.high)

    def __str__(self) -> str:
        text = self._interval()
        if self.odd:
            text = f"odd and {text}" if text != "any finite number" else "odd"
        return f"0 or {text}" if self.zero else text

    def _interval(self) -> str:
        low, high = (v if isinstance(v, int) or v is None else f"{v:g}" for v in (self.low, self.high))
        if low is None and high is None:
            return "any finite number"
        if high is None:
            return f"{'>' if self.low_open else '>='} {low}"
        if low is None:
            return f"{'<' if self.high_open else '<='} {high}"
        return f"in {'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"


def field_range(cls: type, name: str) -> Range | None:
    """The `Range` config class `cls` declares for field `name` (None: not a ranged field)."""
    return getattr(cls, "RANGES", {}).get(name)


def _check_ranges(cls: type, data: dict, cfg: Any, source: str) -> None:
    """Refuse a value `data` sets outside its field's `Range` (one line naming it)."""
    for name in data:
        rng = field_range(cls, name)
        if rng is None:
            continue
        value = getattr(cfg, name)
        values = value if isinstance(value, tuple) else (value,)
        if not all(rng.admits(v) for v in values):
            raise UgnaError(f"{source}: {name} must be {rng}"
                            f"{' (each value)' if isinstance(value, tuple) else ''}, got {value!r}")


def apply_overrides(cfg: T, overrides: dict, source: str = "overrides") -> T:
    """`cfg` with plain `overrides` applied (same rules as `build_config`)."""
    return build_config(type(cfg), overrides, source=source, base=cfg)


def build_config(cls: type[T], data: dict, source: str = "<config>", base: T | None = None) -> T:
    """Apply plain `data` onto `base` (default ``cls()``); unknown keys are an error naming `source`.

    Nested config dataclasses take mappings, ``tuple[Dataclass, ...]`` fields take lists of
    mappings, tuples take lists, a ``Literal`` field one of its values; the fields set are
    checked against the class's `RANGES`, then ``cfg.validate()`` runs if the class defines it.
    """
    if not isinstance(data, dict):
        raise UgnaError(f"{source}: expected a mapping for {cls.__name__}, got {type(data).__name__}")
    fields = dataclasses.fields(cls)
    names = {f.name for f in fields}
    unknown = sorted(set(data) - names)
    if unknown:
        raise UgnaError(f"{source}: unknown {cls.__name__} key {unknown[0]!r}; known keys: "
                        f"{', '.join(sorted(names))}")
    hints = typing.get_type_hints(cls)
    changes = {k: _coerce(hints[k], v, f"{source}: {k}", getattr(base, k, None)) for k, v in data.items()}
    if base is not None:
        cfg = dataclasses.replace(base, **changes)
    else:
        required = [f.name for f in fields if f.default is dataclasses.MISSING
                    and f.default_factory is dataclasses.MISSING and f.name not in changes]
        if required:
            raise UgnaError(f"{source}: {cls.__name__} needs key {required[0]!r}")
        cfg = cls(**changes)
    _check_ranges(cls, data, cfg, source)
    if hasattr(cfg, "validate"):
        cfg.validate()
    return cfg


def _coerce(hint: Any, value: Any, where: str, current: Any) -> Any:
    """Plain YAML `value` -> the type `hint` describes (dataclass, tuple, float...)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        hint = next(a for a in args if a is not type(None))
        origin, args = typing.get_origin(hint), typing.get_args(hint)
    if dataclasses.is_dataclass(hint):
        base = current if dataclasses.is_dataclass(current) else None
        return build_config(hint, value, where, base)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise UgnaError(f"{where}: expected a list, got {value!r}")
        items = args[:1] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        if len(items) != len(value):
            raise UgnaError(f"{where}: expected {len(items)} values, got {len(value)}")
        return tuple(_coerce(h, v, f"{where}[{i}]", None) for i, (h, v) in enumerate(zip(items, value)))
    if origin is typing.Literal and isinstance(value, bool):
        # YAML 1.1 reads an unquoted off / on / no / yes as a bool: give back the spelling
        # the choices use (`grid_seed: off` means "off")
        words = ("on", "yes", "true") if value else ("off", "no", "false")
        match = [a for a in args if isinstance(a, str) and a.lower() in words]
        if len(match) == 1:
            return match[0]
    if origin is typing.Literal:  # a field's declared choices
        if not any(value == a and type(value) is type(a) for a in args):
            choices = ", ".join(str(a) for a in args)
            raise UgnaError(f"{where} must be one of {choices}, got {value!r}")
        return value
    if hint is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if hint in (int, str, bool) and not (type(value) is hint):
        raise UgnaError(f"{where}: expected {hint.__name__}, got {value!r}")
    return value


def config_to_plain(cfg: Any) -> Any:
    """A config dataclass -> plain dicts/lists/scalars (for YAML/JSON; loads back via build_config)."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: config_to_plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [config_to_plain(v) for v in cfg]
    if isinstance(cfg, dict):
        return {k: config_to_plain(v) for k, v in cfg.items()}
    return cfg



def field_docs(cls: type) -> dict[str, str]:
    """The docstring under each field of a dataclass, its first paragraph on one line (for
    ``--help`` texts)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for prev, node in zip(body, body[1:]):
        if (isinstance(prev, ast.AnnAssign) and isinstance(prev.target, ast.Name)
                and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
                and isinstance(node.value.value, str)):
            docs[prev.target.id] = " ".join(inspect.cleandoc(node.value.value).split("\n\n")[0].split())
    return docs
