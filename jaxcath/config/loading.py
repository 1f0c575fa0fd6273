"""Loading a configuration: TOML files, dotted ``key=value`` overrides, and writing it back.

Unknown keys are rejected with the nearest valid name (a removed key read from a file, such as
an earlier run folder's ``config.toml``, is ignored with a warning); every leaf value is checked against its
annotated type (bool, int, float, str or a ``Literal`` choice), then every table's ranges.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re
import tomllib
import typing
import warnings
from pathlib import Path

from ..errors import JaxcathError
from .schema import SweepConfig

if typing.TYPE_CHECKING:
    from _typeshed import DataclassInstance

_D = typing.TypeVar("_D", bound="DataclassInstance")

__all__ = ["load_config", "parse_overrides", "to_toml"]


#: Keys of earlier versions, and what replaced them.
_RENAMED = {"aorta.source": "aorta.mesh"}
#: Keys of earlier versions that were removed, and why: an override gets this in its error, a
#: file (an earlier run folder's config.toml) is read without it and warned about.
_REMOVED = {"optimize.refit_every": "removed: it was never read; every optimisation step re-solves the fit"}


def _nearest(key: str, options: typing.Iterable[str]) -> str:
    if key in _RENAMED:
        return f" (did you mean '{_RENAMED[key]}'?)"
    if key in _REMOVED:
        return f" ({_REMOVED[key]})"
    match = difflib.get_close_matches(key, list(options), n=1, cutoff=0.4)
    return f" (did you mean '{match[0]}'?)" if match else ""


def _show(value: object) -> str:
    """``repr(value)``, shortened to a readable length (a 5000-digit number stays one short line)."""
    text = repr(value)
    return text if len(text) <= 40 else f"{text[:24]}... ({len(text)} characters)"


#: Integers beyond int64 are no count, seed or size a study can take.
_INT_LIMIT = 2**63


def _coerce(key: str, value: object, typ: object) -> object:
    """Check/convert one leaf value against its annotated type."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= _INT_LIMIT:
        what = "be finite" if typ is float else "be an integer below 2**63"
        raise JaxcathError(f"{key} must {what}, got an integer of {len(str(abs(value)))} digits")
    if typing.get_origin(typ) is typing.Literal:
        choices = typing.get_args(typ)
        if not isinstance(value, str) or value not in choices:
            raise JaxcathError(f"{key} must be one of {', '.join(choices)}; got {_show(value)}")
        return value
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise JaxcathError(f"{key} expects true or false, got {_show(value)}")
    if typ is int:
        if isinstance(value, bool):
            raise JaxcathError(f"{key} expects an integer, got {_show(value)}")
        if isinstance(value, int):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(value, str):
            try:
                out = int(value)
            except ValueError:  # also past Python's 4300 digits
                pass
            else:
                return _coerce(key, out, typ)
        raise JaxcathError(f"{key} expects an integer, got {_show(value)}")
    if typ is float:
        if isinstance(value, bool):
            raise JaxcathError(f"{key} expects a number, got {_show(value)}")
        if isinstance(value, (int, float)):
            out = float(value)
        elif isinstance(value, str):
            try:
                out = float(value)
            except (ValueError, OverflowError):
                raise JaxcathError(f"{key} expects a number, got {_show(value)}") from None
        else:
            raise JaxcathError(f"{key} expects a number, got {_show(value)}")
        if not math.isfinite(out):
            raise JaxcathError(f"{key} must be finite, got {_show(value)}")
        return out
    if typ is str:
        if isinstance(value, (dict, list)):
            raise JaxcathError(f"{key} expects a string, got {_show(value)}")
        return str(value)
    raise TypeError(f"unsupported config type {typ!r} for {key}")  # a bug, not user input


def _build(cls: type[_D], data: dict, prefix: str, base: _D | None = None) -> _D:
    """Build dataclass ``cls`` from nested ``data``, starting from ``base`` (or defaults)."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in [k for k in data if f"{prefix}{k}" in _REMOVED]:
        warnings.warn(f"config key '{prefix}{key}' ignored ({_REMOVED[prefix + key]})", FutureWarning, stacklevel=2)
        data = {k: v for k, v in data.items() if k != key}
    for key in data:
        if key not in names:
            full = f"{prefix}{key}"
            valid = [f"{prefix}{n}" for n in names]
            raise JaxcathError(f"unknown config key '{full}'{_nearest(full, valid)}")
    base = base if base is not None else cls()
    values = {}
    for name in names:
        typ = hints[name]
        current = getattr(base, name)
        if name not in data:
            values[name] = current
            continue
        value = data[name]
        if isinstance(typ, type) and dataclasses.is_dataclass(typ):  # a table (not a Literal or scalar)
            if not isinstance(value, dict):
                raise JaxcathError(f"{prefix}{name} is a table; set its keys, e.g. {prefix}{name}.<key>=...")
            values[name] = _build(typ, value, f"{prefix}{name}.", current)
        else:
            values[name] = _coerce(f"{prefix}{name}", value, typ)
    return cls(**values)


def _all_keys(cls: type, prefix: str = "") -> list[str]:
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        typ = hints[f.name]
        if isinstance(typ, type) and dataclasses.is_dataclass(typ):  # a table (not a Literal or scalar)
            out += _all_keys(typ, f"{prefix}{f.name}.")
        else:
            out.append(f"{prefix}{f.name}")
    return out


def parse_overrides(overrides: typing.Sequence[str]) -> dict:
    """Turn ``["a.b=1", "c=x"]`` into a nested dict; values stay strings until checked."""
    valid = _all_keys(SweepConfig)
    tables = {k.rsplit(".", 1)[0] for k in valid if "." in k}
    tree: dict = {}
    for item in overrides:
        if "=" not in item:
            raise JaxcathError(f"override '{item}' must look like key=value (e.g. score.alpha=0.5)")
        key, value = item.split("=", 1)
        key = key.strip()
        if key not in valid:
            hint = "; it is a table, set one of its keys" if key in tables else ""
            raise JaxcathError(f"unknown config key '{key}'{_nearest(key, valid)}{hint}")
        node = tree
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value.strip()
    return tree


def load_config(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> SweepConfig:
    """Load a :class:`SweepConfig` from a TOML file and dotted ``key=value`` overrides.

    Parameters
    ----------
    path : str or Path, optional
        TOML file; ``None`` uses the built-in defaults (identical to ``configs/default.toml``).
    overrides : sequence of str
        ``key=value`` strings applied after the file.
    """
    cfg = SweepConfig()
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise JaxcathError(f"config file '{path}' not found")
        text = ""
        try:
            text = path.read_text(encoding="utf-8-sig")  # a byte-order mark (Windows editors) is not TOML's
            data = tomllib.loads(text)
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise JaxcathError(f"config file '{path}' is not valid TOML: {exc}") from None
        except ValueError:  # an integer past Python's 4300-digit limit
            m = re.search(r"\d[\d_]{4299,}", text)
            where = f"line {text.count(chr(10), 0, m.start()) + 1}: " if m else ""
            digits = len(re.sub(r"\D", "", m.group())) if m else 4301
            raise JaxcathError(
                f"config file '{path}': {where}an integer of {digits} digits; no config value takes a number that large"
            ) from None
        try:
            cfg = _build(SweepConfig, data, "")
        except JaxcathError as exc:
            raise JaxcathError(f"{path}: {exc}") from None
    cfg = _build(SweepConfig, parse_overrides(overrides), "", cfg)
    cfg._check()
    return cfg


def to_toml(cfg: DataclassInstance, prefix: str = "") -> str:
    """Write a config dataclass as TOML (the resolved config of a run)."""
    scalars, tables = [], []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            tables.append((f.name, value))
        else:
            scalars.append(f"{f.name} = {_toml_value(value)}")
    out = []
    if scalars:
        if prefix:
            out.append(f"[{prefix}]")
        out += scalars
        out.append("")
    for name, value in tables:
        out.append(to_toml(value, f"{prefix}.{name}" if prefix else name))
    return "\n".join(out)


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    # a TOML basic string: escape backslash, quote and every control character
    out = []
    for ch in str(value):
        if ch == "\\":
            out.append("\\\\")
        elif ch == '"':
            out.append('\\"')
        elif ord(ch) < 32 or ord(ch) == 127:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'
