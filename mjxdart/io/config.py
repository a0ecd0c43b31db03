"""Run configuration files (TOML) for `mjxdart throw --config` and `mjxdart sweep --config`.

A file has up to three tables, every key optional:

    [run]      board = [x, y, z] (m, throw only), preset = "paper", seed = 0,
               robust_timing = 0.0 (s), robust_velocity = 0.0 (fraction)
    [search]   any field of mjxdart.optim.search.SearchOptions, named as in the dataclass
    [robust]   any field of mjxdart.optim.robust.RobustOptions

TOML has no null: a field whose type allows None takes the string "none". Unknown tables and keys,
and values of the wrong type or range, raise ConfigError naming the field (`search.n_starts`).
Every run writes its resolved configuration (all fields, the defaults included) as config.toml next
to its results; passing that file back with --config repeats the run.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import tomllib
import typing

from mjxdart import modes

RUN_KEYS = {"board": "list", "preset": "str", "seed": "int", "robust_timing": "float", "robust_velocity": "float"}
NONE = "none"  # how a None field is written
# the string modes' Literal types (mjxdart.modes): written and read as strings, checked by the dataclass
_MODE_TYPES = {n for n in dir(modes) if typing.get_origin(getattr(modes, n)) is typing.Literal}


class ConfigError(ValueError):
    """A configuration file or value that cannot be used; the message names the field."""


def _sections() -> dict[str, type]:
    from mjxdart.optim import robust, search

    return {"search": search.SearchOptions, "robust": robust.RobustOptions}


def _kind_of(annotation: str) -> tuple[str, bool]:
    """('int' | 'float' | 'bool' | 'str' | 'tuple', allows None) of a dataclass field annotation string."""
    parts = [p.strip() for p in str(annotation).split("|")]
    nullable = "None" in parts
    base = ["str" if p in _MODE_TYPES else p for p in parts if p != "None"]
    if len(base) != 1 or base[0] not in ("int", "float", "bool", "str", "tuple"):
        raise TypeError(f"unsupported field annotation {annotation!r}")
    return base[0], nullable


def coerce(field: str, value, annotation: str):
    """value (as TOML gives it) as the field's type, or ConfigError naming `field`."""
    kind, nullable = _kind_of(annotation)
    if isinstance(value, str) and value.lower() == NONE:
        if nullable:
            return None
        raise ConfigError(f"{field}: {value!r}, allowed {kind} values only (this field cannot be none)")
    noun = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string", "tuple": "a list"}[kind]
    allowed = noun + (f" or {NONE!r}" if nullable else "")
    if kind == "bool":
        if isinstance(value, bool):
            return value
    elif kind == "int":
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif kind == "float":
        if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
            return float(value)
        allowed = "a finite number" + (f" or {NONE!r}" if nullable else "")
    elif kind == "str":
        if isinstance(value, str):
            return value
    elif kind == "tuple":
        if isinstance(value, list) and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in value):
            return tuple(float(x) for x in value)
        allowed = "a list of finite numbers" + (f" or {NONE!r}" if nullable else "")
    raise ConfigError(f"{field}: {value!r}, allowed {allowed}")


def build(section: str, values: dict):
    """The options dataclass of `section` ('search' or 'robust') from a table of its fields (the
    rest at their defaults); ConfigError names an unknown key or a bad value."""
    cls = _sections()[section]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"{section}.{unknown[0]}: unknown field, allowed {', '.join(sorted(fields))}")
    kwargs = {k: coerce(f"{section}.{k}", v, fields[k].type) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ValueError as e:  # the dataclass's own range checks name the field as Class.field
        raise ConfigError(str(e).replace(f"{cls.__name__}.", f"{section}.")) from None


def read(path: str | os.PathLike) -> dict:
    """{"run": {...}, "search": {...}, "robust": {...}} of a TOML file, each table's keys and types
    checked (the options themselves are built by `build`)."""
    p = pathlib.Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"--config: {str(p)!r} does not exist") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"--config: {str(p)!r} is not a TOML file: {e}") from None
    tables = {"run", *_sections()}
    unknown = sorted(set(data) - tables)
    if unknown:
        raise ConfigError(f"{unknown[0]}: unknown table, allowed {', '.join(sorted(tables))}")
    for name in data:
        if not isinstance(data[name], dict):
            raise ConfigError(f"{name}: allowed a table ([{name}]), not {data[name]!r}")
    run = dict(data.get("run", {}))
    bad = sorted(set(run) - set(RUN_KEYS))
    if bad:
        raise ConfigError(f"run.{bad[0]}: unknown key, allowed {', '.join(sorted(RUN_KEYS))}")
    for k, v in run.items():
        if RUN_KEYS[k] == "list":
            ok = isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
            if not ok:
                raise ConfigError(f"run.{k}: {v!r}, allowed a list of 3 numbers (m)")
            run[k] = [float(x) for x in v]
        else:
            run[k] = coerce(f"run.{k}", v, RUN_KEYS[k])
    return {"run": run, **{s: dict(data.get(s, {})) for s in _sections()}}


def _toml_value(v) -> str:
    if v is None:
        return f'"{NONE}"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def dumps(run: dict, search, robust=None, header: str = "") -> str:
    """The resolved configuration as TOML text: [run], every SearchOptions field, and RobustOptions'
    fields when the run hardens its throw."""
    lines = [f"# {line}" for line in header.splitlines()] + ["[run]"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in run.items() if v is not None]
    for name, opts in (("search", search), ("robust", robust)):
        if opts is None:
            continue
        lines += ["", f"[{name}]"] + [f"{f.name} = {_toml_value(getattr(opts, f.name))}" for f in dataclasses.fields(opts)]
    return "\n".join(lines) + "\n"


def write(path: str | os.PathLike, run: dict, search, robust=None, header: str = "") -> None:
    """Writes dumps(...) to path atomically."""
    from mjxdart.io import plan_io

    plan_io.atomic_write_text(path, dumps(run, search, robust, header))


def field_names(section: str) -> typing.Iterable[str]:
    """The keys a table takes."""
    return RUN_KEYS if section == "run" else [f.name for f in dataclasses.fields(_sections()[section])]
