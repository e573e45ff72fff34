"""Reading TOML files into typed, validated tables: one mechanism for every config file.

A config file is declared once as :class:`Table` subclasses (msgspec structs): each key is one
annotated field whose type says what is allowed and whose default is the only place that
default is stated::

    class TakeConfig(Table):
        order: choice("fixed", "shuffle", doc="take order") = "fixed"
        seed: integer(0, 2**63 - 1, doc="seed of the shuffled order") = 0
        beat_timeout_beats: number(1, 100, doc="no beat for this many periods: failure") = 4.0

:func:`load_toml` reads a file into such a table. Everything it refuses raises
:class:`visemecap.errors.ConfigError` (a missing or unreadable file raises
:class:`visemecap.errors.InputError`); the message names the file, the key path
(``cameras[1].fps``), what was wrong and what is allowed. Unknown keys are refused, so a typo
is never silently ignored. Every number is declared with a lower and an upper bound, so NaN
and infinity never pass. Checks across keys go in ``__post_init__`` and report through
:func:`invalid`.

:func:`key_rows` and :func:`markdown_table` turn the same declarations into the key tables of
the documentation: a ``<!-- keys: module:Table -->`` ... ``<!-- end keys -->`` block in a
Markdown file is rewritten by ``python -m visemecap.config_files docs/FILE.md``, and a test
fails when a block is out of step.

Adding a key is one line in its table, e.g. in ``visemecap.rig.config.CameraConfig``::

    trigger: choice("free", "external", doc="frame trigger") = "free"

then ``python -m visemecap.config_files docs/rig.md`` to regenerate the key table.
"""

from __future__ import annotations

import importlib
import math
import re
import sys
import threading
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal, NoReturn, TypeVar

import msgspec
from msgspec import Meta
from msgspec import inspect as mi

from visemecap.errors import ConfigError, InputError

__all__ = [
    "Table",
    "TableError",
    "allowed",
    "array",
    "choice",
    "decode_table",
    "describe",
    "doc_tables",
    "flag",
    "integer",
    "invalid",
    "key_rows",
    "load_toml",
    "markdown_table",
    "number",
    "pair",
    "read_toml",
    "text",
    "type_name",
    "update_doc",
]

T = TypeVar("T")


class Table(msgspec.Struct, forbid_unknown_fields=True, frozen=True):
    """Base of every config table: unknown keys refused, values immutable once read."""


# --- declaring keys ----------------------------------------------------------------------


def number(low: float, high: float, doc: str = "", *, above: bool = False) -> Any:
    """A float key from ``low`` (exclusive if ``above``) to ``high``, both finite.

    Integers in the file are accepted (``fps = 60``); booleans, NaN and infinities are not.
    """
    if not (math.isfinite(low) and math.isfinite(high) and low <= high):
        raise TypeError(f"number({low}, {high}): bounds must be finite, low <= high")
    if above:
        return Annotated[float, Meta(gt=low, le=high, description=doc)]
    return Annotated[float, Meta(ge=low, le=high, description=doc)]


def integer(low: int, high: int, doc: str = "") -> Any:
    """An integer key from ``low`` to ``high`` inclusive (floats and booleans refused)."""
    return Annotated[int, Meta(ge=low, le=high, description=doc)]


def text(doc: str = "", *, pattern: str | None = None, min_length: int = 1) -> Any:
    """A string key, non-empty unless ``min_length=0``, optionally matching ``pattern``."""
    return Annotated[str, Meta(min_length=min_length, pattern=pattern, description=doc)]


def flag(doc: str = "") -> Any:
    """A ``true``/``false`` key."""
    return Annotated[bool, Meta(description=doc)]


def pair(item: Any, doc: str = "") -> Any:
    """A two-element array key, each element of type ``item`` (e.g. ``integer(2, 100)``)."""
    return Annotated[tuple[item, item], Meta(description=doc)]


def array(item: Any, doc: str = "", *, min_length: int = 1) -> Any:
    """An array key (read as a tuple) of at least ``min_length`` items of type ``item``; an
    array of tables (``[[viseme]]``) when ``item`` is a :class:`Table`."""
    return Annotated[tuple[item, ...], Meta(min_length=min_length, description=doc)]


def choice(*values: str, doc: str = "") -> Any:
    """A string key that must be one of ``values``."""
    return Annotated[Literal[values], Meta(description=doc)]  # type: ignore[valid-type]


class TableError(InputError, ValueError):
    """A value refused by a table's own check (:func:`invalid`).

    Raised inside the decoder it becomes a :class:`ConfigError` naming the file and the full key
    path; raised when a table is made in code (``msgspec.structs.replace``, a CLI override) it
    is an :class:`InputError` on its own (exit 3).
    """

    def __init__(self, key: str, expected: str, got: Any = None, problem: str = ""):
        self.key, self.expected, self.got, self.problem = key, expected, got, problem
        detail = f"key '{key}': " + (f"{problem}; " if problem else "") + f"expected {expected}"
        super().__init__(detail if got is None else f"{detail}, got {got!r}")


# The last TableError raised in this thread: msgspec keeps only its message, _error its fields.
_raised = threading.local()


def invalid(key: str, expected: str, got: Any = None, *, problem: str = "") -> NoReturn:
    """Refuse a value from a table's ``__post_init__`` (checks across keys).

    Parameters
    ----------
    key : str
        The key, relative to the table being checked (``"jitter_ms"``).
    expected : str
        What is allowed, as a phrase (``"[min, max] with min <= max"``).
    got : optional
        The value refused.
    problem : str, optional
        What is wrong, when ``got`` alone does not say it.

    Raises
    ------
    TableError
    """
    exc = TableError(key, expected, got, problem)
    _raised.error = exc
    raise exc


# --- reading ----------------------------------------------------------------------------


def read_toml(path: str | Path) -> tuple[str, dict[str, Any]]:
    """The text of a TOML file and the document it parses to.

    Raises
    ------
    InputError
        The file is missing, a directory or unreadable.
    ConfigError
        The file is not UTF-8 or not valid TOML (key ``"(file)"``).
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a TOML file") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        content = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise ConfigError(
            path,
            "(file)",
            "UTF-8 text (save the file as UTF-8)",
            problem=f"not UTF-8 (byte 0x{raw[exc.start]:02x} on line {line})",
        ) from None
    try:
        return content, tomllib.loads(content)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "(file)", "valid TOML", problem=f"not valid TOML ({exc})") from None


def load_toml(path: str | Path, kind: type[T]) -> T:
    """Read a TOML file into the table type ``kind`` (a :class:`Table` or a union of them).

    Raises
    ------
    InputError
        The file cannot be read as TOML (see :func:`read_toml`).
    ConfigError
        A key is unknown, missing, of the wrong type or out of range.
    """
    _, doc = read_toml(path)
    return decode_table(doc, kind, path)


def decode_table(doc: dict[str, Any], kind: type[T], path: str | Path = "<config>") -> T:
    """Validate an already parsed document (a dict) into ``kind``; errors as :func:`load_toml`."""
    try:
        return msgspec.convert(doc, kind, strict=True)
    except msgspec.ValidationError as exc:
        raise _error(str(exc), doc, kind, path) from None


# --- error messages ---------------------------------------------------------------------


def _error(message: str, doc: Any, kind: Any, path) -> ConfigError:
    what, _, at = message.partition(" - at `")
    steps = _parse_path(at.rstrip("`")) if at else []
    info = mi.type_info(kind)
    # Resolve the steps against the document and the declared types together.
    keys: list[str | int] = []
    value: Any = doc
    for step in steps:
        info = _unwrap(info, value)
        if step == "[...]":  # msgspec elides dict keys: find the entry that fails
            step = _failing_key(value, info.value_type)
        keys.append(step)
        info = _child(info, step)
        value = value[step] if _has(value, step) else None
    declared, info = info, _unwrap(info, value)
    here = _join(keys)

    own = getattr(_raised, "error", None)
    if own is not None and what == str(own):
        _raised.error = None
        return ConfigError(
            path,
            ".".join(k for k in (here, own.key) if k),  # own.key is already a path: "a[0].b"
            own.expected,
            own.got,
            problem=own.problem or None,
        )
    if what.startswith("Object contains unknown field `"):
        name = what.split("`")[1]
        allowed = ", ".join(_field_names(info)) or "none"
        return ConfigError(
            path, _join([*keys, name]), f"one of the keys {allowed}", problem="unknown key"
        )
    if what.startswith("Object missing required field `"):
        name = what.split("`")[1]
        child = _child(info, name)
        expected = describe(child) if child is not None else "a value"
        return ConfigError(path, _join([*keys, name]), expected, problem="missing")
    shown = repr(value)
    got = _Raw(shown[:60] + "...") if len(shown) > 63 else value
    return ConfigError(path, here or "(file)", describe(declared), got)


class _Raw(str):
    """A value already written as repr (from :func:`invalid`): ConfigError prints it as is."""

    def __repr__(self) -> str:
        return str(self)


def _parse_path(at: str) -> list[str | int]:
    """``$.cameras[1].fps`` -> ``["cameras", 1, "fps"]`` (``[...]`` kept for dict keys)."""
    out: list[str | int] = []
    rest = at[1:] if at.startswith("$") else at
    while rest:
        if rest.startswith("."):
            end = min((i for i in (rest.find(".", 1), rest.find("[", 1)) if i > 0), default=-1)
            out.append(rest[1:end] if end > 0 else rest[1:])
            rest = rest[end:] if end > 0 else ""
        elif rest.startswith("[...]"):
            out.append("[...]")
            rest = rest[5:]
        elif rest.startswith("["):
            end = rest.index("]")
            out.append(int(rest[1:end]))
            rest = rest[end + 1 :]
        else:
            break
    return out


def _join(keys: list[str | int]) -> str:
    out = ""
    for k in keys:
        if isinstance(k, int):
            out += f"[{k}]"
        else:
            name = k if k.replace("_", "").replace("-", "").isalnum() else f'"{k}"'
            out += f".{name}" if out else name
    return out


def _has(value: Any, step: str | int) -> bool:
    if isinstance(value, dict):
        return step in value
    return isinstance(value, list) and isinstance(step, int) and 0 <= step < len(value)


def _failing_key(table: Any, value_type: Any) -> str:
    for key, item in table.items() if isinstance(table, dict) else ():
        try:
            msgspec.convert(item, _as_type(value_type), strict=True)
        except msgspec.ValidationError:
            return key
    return "[...]"


def _as_type(info: Any) -> Any:
    # Rebuild a Python type from msgspec's type info for re-checking one entry.
    if isinstance(info, mi.Metadata):
        return _as_type(info.type)
    if isinstance(info, mi.IntType):
        return Annotated[int, Meta(ge=info.ge, le=info.le, gt=info.gt, lt=info.lt)]
    if isinstance(info, mi.FloatType):
        return Annotated[float, Meta(ge=info.ge, le=info.le, gt=info.gt, lt=info.lt)]
    if isinstance(info, mi.StrType):
        return str
    if isinstance(info, mi.TupleType):
        return tuple[tuple(_as_type(t) for t in info.item_types)]
    if isinstance(info, mi.StructType):
        return info.cls
    return Any


def _unwrap(info: Any, value: Any) -> Any:
    """Strip metadata; pick the member of a union that the value is (tag or not-None)."""
    while True:
        if isinstance(info, mi.Metadata):
            info = info.type
        elif isinstance(info, mi.UnionType):
            members = [t for t in info.types if not isinstance(t, mi.NoneType)]
            tagged = [t for t in members if isinstance(t, mi.StructType) and t.tag_field]
            if tagged and isinstance(value, dict):
                found = [t for t in tagged if value.get(t.tag_field) == t.tag]
                if len(found) == 1:
                    info = found[0]
                    continue
            if len(members) == 1:
                info = members[0]
                continue
            return info
        else:
            return info


def _child(info: Any, step: str | int) -> Any:
    if isinstance(info, mi.StructType):
        for f in info.fields:
            if f.encode_name == step:
                return f.type
        if info.tag_field == step:
            return mi.LiteralType(values=(info.tag,))
        return None
    if isinstance(info, (mi.ListType, mi.VarTupleType, mi.SetType, mi.FrozenSetType)):
        return info.item_type
    if isinstance(info, mi.TupleType) and isinstance(step, int) and step < len(info.item_types):
        return info.item_types[step]
    if isinstance(info, mi.DictType):
        return info.value_type
    if isinstance(info, mi.UnionType):
        tags = {t.tag_field for t in info.types if isinstance(t, mi.StructType) and t.tag_field}
        if step in tags:
            values = tuple(t.tag for t in info.types if isinstance(t, mi.StructType))
            return mi.LiteralType(values=values)
    return None


def _field_names(info: Any) -> list[str]:
    if isinstance(info, mi.StructType):
        names = [f.encode_name for f in info.fields]
        return [info.tag_field, *names] if info.tag_field else names
    return []


# --- describing types (error messages and documentation) -------------------------------


def _num(x: float) -> str:
    if isinstance(x, int) or float(x).is_integer():
        v = int(x)
        return f"2**{v.bit_length()} - 1" if v > 10**9 and v & (v + 1) == 0 else f"{v:,}"
    return f"{x:g}"


def _bounds(info: Any) -> str:
    lo = f"> {_num(info.gt)}" if info.gt is not None else None
    lo = lo or (f">= {_num(info.ge)}" if info.ge is not None else None)
    hi = f"< {_num(info.lt)}" if info.lt is not None else None
    hi = hi or (f"<= {_num(info.le)}" if info.le is not None else None)
    if info.ge is not None and info.le is not None:
        return f"{_num(info.ge)} to {_num(info.le)}"
    return " and ".join(x for x in (lo, hi) if x)


def type_name(info: Any) -> str:
    """The TOML type a key takes: ``integer``, ``number``, ``string``, ``[number, number]``..."""
    info = _unwrap(info, None)
    if isinstance(info, mi.BoolType):
        return "boolean"
    if isinstance(info, mi.IntType):
        return "integer"
    if isinstance(info, mi.FloatType):
        return "number"
    if isinstance(info, (mi.StrType, mi.LiteralType)):
        return "string"
    if isinstance(info, mi.TupleType):
        return "[" + ", ".join(type_name(t) for t in info.item_types) + "]"
    if isinstance(info, (mi.ListType, mi.VarTupleType)):
        inner = _unwrap(info.item_type, None)
        if isinstance(inner, mi.StructType):
            return "array of tables"
        return f"array of {type_name(inner)}"
    if isinstance(info, mi.DictType):
        return f"table of {type_name(info.value_type)}"
    if isinstance(info, mi.StructType):
        return "table"
    return "value"


def allowed(info: Any) -> str:
    """The values a key accepts beyond its type (range, choices, pattern), or ``""``."""
    info = _unwrap(info, None)
    if isinstance(info, (mi.IntType, mi.FloatType)):
        return _bounds(info)
    if isinstance(info, mi.LiteralType):
        return " \\| ".join(f'"{v}"' for v in info.values)
    if isinstance(info, mi.StrType):
        parts = ["non-empty"] if info.min_length else []
        if info.pattern:
            parts.append(f"matching `{info.pattern}`")
        return ", ".join(parts)
    if isinstance(info, mi.TupleType):
        inner = {allowed(t) for t in info.item_types}
        return f"each {inner.pop()}" if len(inner) == 1 and "" not in inner else ""
    if isinstance(info, (mi.ListType, mi.VarTupleType)):
        inner = allowed(info.item_type)
        parts = [f"each {inner}"] if inner else []
        if info.min_length:
            parts.insert(0, f"at least {info.min_length}")
        return ", ".join(parts)
    if isinstance(info, mi.DictType):
        inner = allowed(info.value_type)
        inner = inner if not inner or inner.startswith("each ") else f"each {inner}"
        return ", ".join(
            x for x in (f"at least {info.min_length}" if info.min_length else "", inner) if x
        )
    return ""


def _doc(info: Any) -> str:
    """The ``doc`` a key was declared with (looked up through ``| None``)."""
    if isinstance(info, mi.Metadata):
        return (info.extra_json_schema or {}).get("description", "") or _doc(info.type)
    if isinstance(info, mi.UnionType):
        return next((d for d in map(_doc, info.types) if d), "")
    return ""


def describe(info: Any) -> str:
    """A phrase for error messages: ``a number from 1 to 2,000 (frame rate, Hz)``."""
    meta_doc = _doc(info)
    info = _unwrap(info, None)
    name = type_name(info)
    if isinstance(info, mi.BoolType):
        phrase = "true or false"
    elif isinstance(info, mi.LiteralType):
        phrase = "one of " + ", ".join(f'"{v}"' for v in info.values)
    elif isinstance(info, mi.StructType):
        phrase = "a table with the keys " + ", ".join(_field_names(info))
    elif isinstance(info, mi.StrType):
        phrase = "a non-empty string" if info.min_length else "a string"
        phrase += f" matching '{info.pattern}'" if info.pattern else ""
    else:
        article = "an" if name[0] in "aeiou" else "a"
        rng = allowed(info).replace(" \\| ", " or ").replace("`", "'")
        if rng and rng[0].isdigit() or rng.startswith("-"):
            rng = f"from {rng}"
        phrase = f"{article} {name}" + (f" {rng}" if rng else "")
    return f"{phrase} ({meta_doc})" if meta_doc else phrase


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return _num(value).replace(",", "_") if value > 10**9 else str(value)
    return str(value)


def key_rows(kind: Any, prefix: str = "") -> list[tuple[str, str, str, str, str]]:
    """Every key a table type declares, nested tables flattened.

    Returns
    -------
    list of (key, type, default, allowed, description)
        ``key`` is the dotted path (``metronome.sim.ppm``, ``cameras[].uri``); ``default`` is
        ``required`` for a key without one and ``computed`` for an optional key whose default
        depends on others (declared ``None``).
    """
    rows: list[tuple[str, str, str, str, str]] = []
    info = _unwrap(mi.type_info(kind), None)
    if info.tag_field:
        rows.append(
            (prefix + info.tag_field, "string", "required", f'"{info.tag}"', "selects these keys")
        )
    for f in info.fields:
        key = prefix + f.encode_name
        ftype = _unwrap(f.type, None)
        doc = _doc(f.type)
        if isinstance(ftype, mi.StructType):
            rows.extend(key_rows(ftype.cls, key + "."))
            continue
        if isinstance(ftype, (mi.ListType, mi.VarTupleType)):
            inner = _unwrap(ftype.item_type, None)
            if isinstance(inner, mi.StructType):
                rows.extend(key_rows(inner.cls, key + "[]."))
                continue
        if f.required:
            default = "required"
        elif f.default is None or f.default is msgspec.NODEFAULT:
            default = "computed"
        else:
            default = _toml_value(f.default)
        rows.append((key, type_name(ftype), default, allowed(ftype), doc))
    return rows


def markdown_table(kind: Any, prefix: str = "") -> str:
    """:func:`key_rows` as a Markdown table (the key tables in ``docs/``)."""
    lines = ["| key | type | default | allowed | meaning |", "| --- | --- | --- | --- | --- |"]
    for key, kind_name, default, rng, doc in key_rows(kind, prefix):
        default = default if default in ("required", "computed") else f"`{default}`"
        lines.append(f"| `{key}` | {kind_name} | {default} | {rng} | {doc} |")
    return "\n".join(lines) + "\n"


# --- key tables in the documentation --------------------------------------------------

_DOC_BLOCK = re.compile(
    r"(<!-- keys: (?P<target>[\w.]+:\w+)(?: prefix=(?P<prefix>\S+))? -->\n)"
    r"(?P<body>.*?)"
    r"(<!-- end keys -->)",
    re.S,
)


def doc_tables(markdown: str) -> list[tuple[str, str, str]]:
    """The generated key tables a Markdown text holds.

    Returns
    -------
    list of (target, current body, body the declarations give)
        ``target`` is ``module:Table`` as written in the block's opening
        ``<!-- keys: module:Table -->`` comment.
    """
    out = []
    for m in _DOC_BLOCK.finditer(markdown):
        module, _, name = m["target"].partition(":")
        kind = getattr(importlib.import_module(module), name)
        out.append((m["target"], m["body"], markdown_table(kind, m["prefix"] or "")))
    return out


def update_doc(path: str | Path) -> bool:
    """Rewrite the generated key tables of a Markdown file; True if anything changed."""
    path = Path(path)
    old = path.read_text(encoding="utf-8")

    def fill(m: re.Match) -> str:
        module, _, name = m["target"].partition(":")
        kind = getattr(importlib.import_module(module), name)
        return m[1] + markdown_table(kind, m["prefix"] or "") + m[5]

    new = _DOC_BLOCK.sub(fill, old)
    if new != old:
        path.write_text(new, encoding="utf-8")
    return new != old


if __name__ == "__main__":  # python -m visemecap.config_files docs/*.md
    for doc in sys.argv[1:]:
        print(f"{doc}: {'updated' if update_doc(doc) else 'up to date'}")
