"""The one strict loader of typed configs (dataclasses) from TOML tables.

Every config of the project (``[planner]``, ``[tasks]``, ``[generate]``, ``[scenes.*]``,
``[real]``, the training run files) is a dataclass whose field names are the TOML keys and
whose annotations are the types. ``from_table`` builds one from a table; ``StrictConfig``
checks the fields however the object was made (a TOML table, a CLI override, a constructor
call in code), then ``check()`` tests ranges and related fields together. Every mistake is
one line naming the key and the value: ``planner.knots = '24': expected an integer``.

What is accepted: an ``int`` for a ``float`` (made a float), a list for a ``tuple`` (made a
tuple, each element checked, fixed lengths counted), a table for a nested config, ``None``
only where the annotation allows it. A ``bool`` is never a number.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import types
import typing
from functools import lru_cache
from typing import Any, ClassVar

from rlmm_core.errors import UserError

_NAMES = {int: "an integer", float: "a number", bool: "true or false", str: "a string", dict: "a table"}


@lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def describe(tp: Any) -> str:
    """How an annotation reads in an error message."""
    if tp in _NAMES:
        return _NAMES[tp]
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {describe(args[0]).removeprefix('an ').removeprefix('a ')}s"
        return f"a list of {len(args)} values"
    if origin in (typing.Union, types.UnionType):
        return " or ".join("nothing" if a is type(None) else describe(a) for a in args)
    if origin is dict:
        return "a table"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return getattr(tp, "__name__", str(tp))


def coerce(value: Any, tp: Any, where: str, error: type[Exception] = UserError) -> Any:
    """``value`` as annotation ``tp`` wants it, or ``error("<where> = <value>: expected ...")``."""
    if tp is Any:
        return value
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    bad = error(f"{where} = {value!r}: expected {describe(tp)}")
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return coerce(value, a, where, error)
            except error:
                pass
        raise bad
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise bad
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{where}[{i}]", error) for i, v in enumerate(value))
        if len(value) != len(args):
            raise error(f"{where} = {list(value)!r}: expected {len(args)} values, got {len(value)}")
        return tuple(coerce(v, a, f"{where}[{i}]", error) for i, (v, a) in enumerate(zip(value, args)))
    if origin is dict or tp is dict:
        if isinstance(value, dict):
            return value
        raise bad
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, dict):
            return from_table(tp, value, where, error)
        raise bad
    if isinstance(value, bool):
        if tp is bool:
            return value
        raise bad
    if tp is float and isinstance(value, numbers.Real):
        return float(value)
    if tp is int and isinstance(value, numbers.Integral):
        return int(value)
    if tp is str and isinstance(value, str):
        return value
    raise bad


def from_table(cls: type, data: Any, where: str, error: type[Exception] | None = None) -> Any:
    """Build config dataclass ``cls`` from TOML table ``data`` (``where``: its dotted path).

    Unknown keys fail (a typo must not fall back to a default silently); every value is
    checked against its field's annotation, nested tables build nested configs."""
    error = error or getattr(cls, "ERROR", UserError)
    if not isinstance(data, dict):
        raise error(f"{where}: expected a table, got {data!r}")
    known = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - known)
    if unknown:
        raise error(f"{where}: unknown key(s) {', '.join(map(str, unknown))} (known: {', '.join(sorted(known))})")
    hints = _hints(cls)
    kwargs = {k: coerce(v, hints[k], f"{where}.{k}" if where else k, error) for k, v in data.items()}
    return cls(**kwargs)


def check_fields(obj: Any, where: str, error: type[Exception] = UserError) -> None:
    """Check every field of dataclass ``obj`` against its annotation, storing the coerced
    values (list -> tuple, int -> float, table -> nested config); frozen classes too."""
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        new = coerce(value, hints[f.name], f"{where}.{f.name}" if where else f.name, error)
        if new is not value:
            object.__setattr__(obj, f.name, new)


class StrictConfig:
    """Base of every config dataclass: ``SECTION`` is the table's dotted name in messages,
    ``ERROR`` the package's user-error type; field types are checked on creation, then
    ``check()`` (ranges, related fields) runs."""

    SECTION: ClassVar[str] = ""
    ERROR: ClassVar[type[Exception]] = UserError

    def __post_init__(self) -> None:
        check_fields(self, self.SECTION, self.ERROR)
        self.check()

    def check(self) -> None:
        """Ranges and related fields together; a subclass raises ``self.ERROR`` with one line."""

    @classmethod
    def from_dict(cls, data: Any, where: str | None = None):
        return from_table(cls, data, cls.SECTION if where is None else where, cls.ERROR)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)  # type: ignore[call-overload]

    # ------------------------------------------------------------------ checks for check()
    def _name(self, key: str) -> str:
        return f"{self.SECTION}.{key}" if self.SECTION else key

    def require(self, cond: bool, message: str) -> None:
        if not cond:
            raise self.ERROR(message)

    def in_range(self, *keys: str, lo: float = -math.inf, hi: float = math.inf, lo_open: bool = False,
                 hi_open: bool = False) -> None:  # fmt: skip
        """Each of ``keys`` within [lo, hi] (``lo_open`` / ``hi_open``: the bound excluded)."""
        for key in keys:
            v = getattr(self, key)
            ok = (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
            if not ok:
                if hi == math.inf:
                    want = f"> {lo:g}" if lo_open else f">= {lo:g}"
                elif lo == -math.inf:
                    want = f"< {hi:g}" if hi_open else f"<= {hi:g}"
                else:
                    want = f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
                raise self.ERROR(f"{self._name(key)} = {v!r}: must be {want}")

    def ordered_pair(self, *keys: str, lo: float = -math.inf) -> None:
        """Each of ``keys`` a [min, max] pair with ``lo <= min <= max``."""
        for key in keys:
            v = getattr(self, key)
            if len(v) != 2 or not lo <= v[0] <= v[1]:
                bound = "" if lo == -math.inf else f"{lo:g} <= "
                raise self.ERROR(f"{self._name(key)} = {list(v)!r}: must be [min, max] with {bound}min <= max")
