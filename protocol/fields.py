"""Strict, typed reading of decoded JSON, with field paths in every error.

`Fields` wraps one JSON object. Each accessor checks presence and type, applies
bounds, and raises the caller's error type naming the full path
(``radio.tx_power_w``) and the bad value. ``done()`` rejects unknown keys, so a
typo in a file is an error rather than a silently ignored setting.

`params_from_mapping` builds a frozen parameter dataclass from a JSON object: the
dataclass validates itself in ``__post_init__`` (raising `ProtocolError` with the
field name) and this module prefixes the path.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from protocol.errors import ProtocolError, fmt_value

__all__ = ["Fields", "MISSING", "params_from_mapping", "check", "join_path"]

T = TypeVar("T")


class _Missing:
    def __repr__(self) -> str:
        return "MISSING"


MISSING: Any = _Missing()


def join_path(path: str, name: str | int) -> str:
    if isinstance(name, int):
        return f"{path}[{name}]"
    return f"{path}.{name}" if path else name


def check(ok: bool, field: str, value: object, message: str) -> None:
    """Raise ``ProtocolError(field, ...)`` unless ``ok``. For ``__post_init__`` checks."""
    if not ok:
        raise ProtocolError(field, f"{message} (got {fmt_value(value)})")


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


class Fields:
    """Typed access to one JSON object at ``path``."""

    def __init__(
        self, obj: object, path: str = "", error: type[ProtocolError] = ProtocolError
    ) -> None:
        self.path = path
        self.error = error
        if not isinstance(obj, Mapping):
            raise error(path or "<root>", f"expected an object, got {fmt_value(obj)}")
        self.obj = obj
        self._used: set[str] = set()

    # -- helpers -----------------------------------------------------------------
    def fail(self, name: str | int, message: str) -> typing.NoReturn:
        raise self.error(join_path(self.path, name), message)

    def has(self, name: str) -> bool:
        return name in self.obj

    def raw(self, name: str, default: Any = MISSING) -> Any:
        self._used.add(name)
        if name not in self.obj:
            if default is MISSING:
                self.fail(name, "missing required field")
            return default
        return self.obj[name]

    def done(self) -> None:
        extra = sorted(set(self.obj) - self._used)
        if extra:
            self.fail(extra[0], "unknown field")

    # -- scalars -----------------------------------------------------------------
    def number(
        self,
        name: str,
        default: Any = MISSING,
        *,
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
    ) -> float:
        value = self.raw(name, default)
        if value is default and default is not MISSING:
            return value
        return self.check_number(value, name, min=min, max=max, positive=positive)

    def check_number(
        self,
        value: object,
        name: str | int,
        *,
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
    ) -> float:
        if not _is_number(value):
            self.fail(name, f"expected a number, got {fmt_value(value)}")
        try:
            x = float(value)  # type: ignore[arg-type]
        except OverflowError:  # an integer beyond the largest double
            x = math.inf
        if not math.isfinite(x):
            self.fail(name, f"expected a finite number, got {fmt_value(value)}")
        if positive and x <= 0:
            self.fail(name, f"must be > 0, got {fmt_value(value)}")
        if min is not None and x < min:
            self.fail(name, f"must be >= {min}, got {fmt_value(value)}")
        if max is not None and x > max:
            self.fail(name, f"must be <= {max}, got {fmt_value(value)}")
        return x

    def integer(
        self, name: str, default: Any = MISSING, *, min: int | None = None, max: int | None = None
    ) -> int:
        value = self.raw(name, default)
        if value is default and default is not MISSING:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, f"expected an integer, got {fmt_value(value)}")
        if min is not None and value < min:
            self.fail(name, f"must be >= {min}, got {fmt_value(value)}")
        if max is not None and value > max:
            self.fail(name, f"must be <= {max}, got {fmt_value(value)}")
        return value

    def string(
        self, name: str, default: Any = MISSING, *, choices: typing.Iterable[str] | None = None
    ) -> str:
        value = self.raw(name, default)
        if value is default and default is not MISSING:
            return value
        if not isinstance(value, str):
            self.fail(name, f"expected a string, got {fmt_value(value)}")
        if choices is not None and value not in set(choices):
            self.fail(name, f"must be one of {sorted(choices)}, got {fmt_value(value)}")
        return value

    def boolean(self, name: str, default: Any = MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(name, f"expected true or false, got {fmt_value(value)}")
        return value

    # -- containers --------------------------------------------------------------
    def obj_at(self, name: str, default: Any = MISSING) -> Fields | None:
        value = self.raw(name, default)
        if value is None and default is None:
            return None
        return Fields(value, join_path(self.path, name), self.error)

    def array(self, name: str, default: Any = MISSING, *, min_len: int = 0) -> list:
        value = self.raw(name, default)
        if value is default and default is not MISSING:
            return value
        if not isinstance(value, list):
            self.fail(name, f"expected a list, got {fmt_value(value)}")
        if len(value) < min_len:
            self.fail(name, f"expected at least {min_len} item(s), got {len(value)}")
        return value

    def vector(self, name: str, length: int, default: Any = MISSING) -> tuple[float, ...]:
        value = self.raw(name, default)
        if value is default and default is not MISSING:
            return value
        return self.check_vector(value, name, length)

    def check_vector(self, value: object, name: str | int, length: int) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != length:
            self.fail(name, f"expected a list of {length} numbers, got {fmt_value(value)}")
        where = join_path(self.path, name)
        sub = Fields({}, where, self.error)
        return tuple(sub.check_number(v, i) for i, v in enumerate(value))


def _field_kind(tp: Any) -> Any:
    """Strip ``X | None`` to X; return the underlying annotation."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else tp
    return tp


def params_from_mapping(cls: type[T], obj: object, path: str, error=ProtocolError) -> T:
    """Build the frozen dataclass ``cls`` from a JSON object, strictly.

    Supported field types: float, int, str, bool, tuple[float, ...] and Optional
    versions of these. Missing fields take the dataclass default.
    """
    f = Fields(obj, path, error)
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for field in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not field.init or field.name not in f.obj:
            continue
        value = f.raw(field.name)
        tp = _field_kind(hints[field.name])
        allow_none = tp is not hints[field.name]
        if value is None and allow_none:
            kwargs[field.name] = None
        elif tp is float:
            kwargs[field.name] = f.check_number(value, field.name)
        elif tp is int:
            if isinstance(value, bool) or not isinstance(value, int):
                f.fail(field.name, f"expected an integer, got {fmt_value(value)}")
            kwargs[field.name] = value
        elif tp is bool:
            if not isinstance(value, bool):
                f.fail(field.name, f"expected true or false, got {fmt_value(value)}")
            kwargs[field.name] = value
        elif tp is str:
            if not isinstance(value, str):
                f.fail(field.name, f"expected a string, got {fmt_value(value)}")
            kwargs[field.name] = value
        elif typing.get_origin(tp) is tuple:
            if not isinstance(value, list):
                f.fail(field.name, f"expected a list of numbers, got {fmt_value(value)}")
            sub = Fields({}, join_path(path, field.name), error)
            kwargs[field.name] = tuple(sub.check_number(v, i) for i, v in enumerate(value))
        else:  # pragma: no cover - a programming error in a params class
            raise TypeError(f"unsupported field type {tp!r} in {cls.__name__}")
    f.done()
    try:
        return cls(**kwargs)
    except ProtocolError as exc:
        raise error(join_path(path, exc.path), exc.message) from None
