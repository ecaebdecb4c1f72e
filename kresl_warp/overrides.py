"""Every field of a command's typed config from the command line and from a file.

One generic layer over nested dataclasses (``kresl train``, ``eval``, ``collect``, ``fit-kernel``):

* ``--set a.b.c=value`` sets one field, the text parsed by the field's type hint: ``bool``
  (true/false, yes/no, on/off, 1/0), ``int``, ``float`` (finite only), ``str``, ``X | None``
  (``none``), ``tuple[...]`` (``1,2`` or ``[1,2]``), ``Literal[...]``, ``dict[str, str]`` (one
  key: ``a.b.key=value``). The path starts at the config's root; its first section may be left
  out where the rest is unambiguous (``command.d_min`` is ``env.command.d_min`` in ``kresl
  train``), and the root may be named (``train.seed``). In a command with a terrain, a key
  without a dot is a terrain parameter (``--set rise=0.05``), as before.
* ``--config FILE`` starts from the JSON a run wrote (or any part of it); unknown keys are
  refused.
* Ranges and choices come from field metadata: ``field(default=..., metadata={"gt": 0})`` with
  ``gt``/``ge``/``lt``/``le`` (element-wise on tuples), ``choices`` (a tuple, or a callable giving
  one) and ``ordered`` (a tuple that must not decrease). Floats must be finite everywhere.
* Every refusal is a one-line :class:`BadInput` naming the field and what it accepts.

Precedence, lowest first: dataclass defaults, preset, ``--config`` file, explicit flags, ``--set``
(:func:`resolve`).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Iterator

from kresl_warp.errors import BadInput

_NONE_WORDS = ("none", "null")
_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


# ----------------------------------------------------------------------------------------------
# the tree of fields
# ----------------------------------------------------------------------------------------------


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_optional(hint) -> tuple[bool, Any]:
    """(True, X) for ``X | None`` / ``Optional[X]``; (False, hint) otherwise."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(hint)) == 2:
            return True, args[0]
    return False, hint


def _fields(obj) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(obj) if f.init}


def sections(obj, prefix: tuple[str, ...] = ()) -> Iterator[tuple[str, ...]]:
    """The paths of every nested dataclass field under ``obj`` (depth first)."""
    for name in _fields(obj):
        value = getattr(obj, name)
        if dataclasses.is_dataclass(value):
            yield prefix + (name,)
            yield from sections(value, prefix + (name,))


def walk(obj, prefix: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], Any, Any, dataclasses.Field]]:
    """(path, owner, hint, field) of every leaf field under ``obj``."""
    hints = _hints(type(obj))
    for name, f in _fields(obj).items():
        value = getattr(obj, name)
        if dataclasses.is_dataclass(value):
            yield from walk(value, prefix + (name,))
        else:
            yield prefix + (name,), obj, hints[name], f


# ----------------------------------------------------------------------------------------------
# what a field accepts
# ----------------------------------------------------------------------------------------------


def _choices(meta) -> tuple | None:
    c = meta.get("choices")
    if c is None:
        return None
    return tuple(c() if callable(c) else c)


def _num(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _range_text(meta) -> str:
    lo = ("(", meta["gt"]) if "gt" in meta else ("[", meta["ge"]) if "ge" in meta else None
    hi = (")", meta["lt"]) if "lt" in meta else ("]", meta["le"]) if "le" in meta else None
    if lo and hi:
        return f" in {lo[0]}{_num(lo[1])}, {_num(hi[1])}{hi[0]}"
    if lo:
        return f" {'>' if lo[0] == '(' else '>='} {_num(lo[1])}"
    if hi:
        return f" {'<' if hi[0] == ')' else '<='} {_num(hi[1])}"
    return ""


def bounds(cls, name: str) -> dict[str, Any]:
    """The ``gt``/``ge``/``lt``/``le`` metadata of field ``name`` of dataclass ``cls``, as keywords of
    :func:`kresl_warp.checks.number`: a flag checks its value against the range its field holds."""
    meta = {f.name: f.metadata for f in dataclasses.fields(cls)}[name]
    return {k: meta[k] for k in ("gt", "ge", "lt", "le") if k in meta}


def describe(hint, meta=None) -> str:
    """What a field of type ``hint`` (with metadata ``meta``) accepts, in words."""
    meta = meta or {}
    optional, hint = _is_optional(hint)
    tail = " or none" if optional else ""
    choices = _choices(meta)
    if typing.get_origin(hint) is typing.Literal:
        choices = typing.get_args(hint)
    if choices is not None:
        return "one of: " + ", ".join(map(str, choices)) + tail
    rng = _range_text(meta)
    if hint is bool:
        return "true or false" + tail
    if hint is int:
        return f"an integer{rng}" + tail
    if hint is float:
        return f"a finite number{rng}" + tail
    if hint is str:
        return "a string" + tail
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {describe(args[0], {})}s{rng.replace(' in', ' each in') if rng else ''}, " \
                   f"as a,b,... or [a,b,...]" + tail
        kinds = {describe(a, {}) for a in args}
        what = "numbers" if kinds <= {"a finite number", "an integer"} else "values"
        order = ", not decreasing" if meta.get("ordered") else ""
        each = f" (each{rng}{order})" if rng or order else ""
        return f"{len(args)} {what} as a,b{each}" + tail
    if origin is dict:
        return "key=value pairs" + tail
    return getattr(hint, "__name__", str(hint)) + tail


def _bad(where: str, path: str, hint, meta, got) -> BadInput:
    return BadInput(f"{where}{path} needs {describe(hint, meta)}, got {got!r}")


def _parse_scalar(hint, text: str) -> Any:
    """``text`` as a ``hint`` value; ValueError if it is not one."""
    s = text.strip()
    if hint is bool:
        if s.lower() in _TRUE:
            return True
        if s.lower() in _FALSE:
            return False
        raise ValueError(s)
    if hint is int:
        try:
            return int(s)
        except ValueError:
            f = float(s)  # "1e3", "4.0"
            if math.isfinite(f) and f == int(f):
                return int(f)
            raise
    if hint is float:
        v = float(s)
        if not math.isfinite(v):
            raise ValueError(s)
        return v
    if hint is str:
        return text
    if typing.get_origin(hint) is typing.Literal:
        for choice in typing.get_args(hint):
            if str(choice) == s:
                return choice
        raise ValueError(s)
    raise ValueError(f"cannot parse {hint}")


def _tuple(args: tuple, items, scalar) -> tuple:
    """``items`` as a ``tuple[*args]`` (or ``tuple[X, ...]``) value, each through ``scalar(type,
    item)``; ValueError where the count or an item does not fit."""
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(scalar(args[0], v) for v in items)
    if len(items) != len(args):
        raise ValueError(items)
    return tuple(scalar(a, v) for a, v in zip(args, items))


def parse_text(hint, text: str, path: str, meta=None, where: str = "") -> Any:
    """The value of a ``--set`` text for a field of type ``hint``, checked against ``meta``."""
    meta = meta or {}
    optional, inner = _is_optional(hint)
    if optional and text.strip().lower() in _NONE_WORDS:
        return None
    origin, args = typing.get_origin(inner), typing.get_args(inner)
    try:
        if origin is tuple:
            s = text.strip()
            if s[:1] in "[(" and s[-1:] in "])":
                s = s[1:-1]
            parts = [p for p in (p.strip() for p in s.split(",")) if p] if s.strip() else []
            value = _tuple(args, parts, _parse_scalar)
        else:
            value = _parse_scalar(inner, text)
    except ValueError:
        raise _bad(where, path, hint, meta, text) from None
    check_range(value, path, hint, meta, where)
    return value


def check_json(hint, value, path: str, meta=None, where: str = "") -> Any:
    """A value read from a JSON file for a field of type ``hint``: the field's type (ints for
    floats, lists for tuples), finite, in range; else :class:`BadInput`."""
    meta = meta or {}
    optional, inner = _is_optional(hint)
    if value is None:
        if optional:
            return None
        raise _bad(where, path, hint, meta, value)
    origin, args = typing.get_origin(inner), typing.get_args(inner)

    def scalar(h, v):
        if h is bool:
            if isinstance(v, bool):
                return v
        elif h is int:
            if isinstance(v, int) and not isinstance(v, bool):
                return v
            if isinstance(v, float) and math.isfinite(v) and v == int(v):
                return int(v)
        elif h is float:
            if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
                return float(v)
        elif h is str:
            if isinstance(v, str):
                return v
        elif typing.get_origin(h) is typing.Literal:
            if v in typing.get_args(h):
                return v
        raise ValueError

    try:
        if origin is tuple:
            if not isinstance(value, (list, tuple)):
                raise ValueError
            out = _tuple(args, value, scalar)
        elif origin is dict:
            if not isinstance(value, dict) or not all(isinstance(v, (str, int, float)) and not isinstance(v, bool)
                                                      for v in value.values()):
                raise ValueError
            out = {str(k): str(v) for k, v in value.items()}
        else:
            out = scalar(inner, value)
    except ValueError:
        raise _bad(where, path, hint, meta, value) from None
    check_range(out, path, hint, meta, where)
    return out


def check_range(value, path: str, hint, meta, where: str = "") -> None:
    """Refuse a non-finite float, a value outside the metadata's range or choices, or a
    decreasing ``ordered`` tuple."""
    if value is None:
        return
    items = value if isinstance(value, tuple) else (value,)
    choices = _choices(meta)
    for v in items:
        if isinstance(v, float) and not math.isfinite(v):
            raise _bad(where, path, hint, meta, value)
        if choices is not None and v not in choices:
            raise _bad(where, path, hint, meta, value)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if ("gt" in meta and not v > meta["gt"]) or ("ge" in meta and not v >= meta["ge"]) or \
                    ("lt" in meta and not v < meta["lt"]) or ("le" in meta and not v <= meta["le"]):
                raise _bad(where, path, hint, meta, value)
    if meta.get("ordered") and isinstance(value, tuple) and any(a > b for a, b in zip(value, value[1:])):
        raise _bad(where, path, hint, meta, value)


def validate(cfg, where: str = "", root: str = "") -> None:
    """Check every leaf of ``cfg`` (types were checked on the way in): finite floats, ranges,
    choices; then each dataclass's own ``check()``/``validate()``, if it has one."""
    for path, owner, hint, f in walk(cfg):
        check_range(getattr(owner, path[-1]), _label(path, root), hint, f.metadata, where)
    _own_checks(cfg)


def _own_checks(obj) -> None:
    for name in _fields(obj):
        value = getattr(obj, name)
        if dataclasses.is_dataclass(value):
            _own_checks(value)
    for method in ("check", "validate"):
        fn = getattr(obj, method, None)
        if callable(fn):
            fn()


# ----------------------------------------------------------------------------------------------
# --set and --config
# ----------------------------------------------------------------------------------------------


def _names(obj) -> str:
    return ", ".join(_fields(obj))


def find_path(cfg, key: str, root: str, where: str = "") -> tuple[str, ...]:
    """The field path of a dotted ``key``: from the root (``root.`` may lead), or from the one
    section whose name the key starts with (``command.d_min`` -> ``env.command.d_min``)."""
    names = tuple(p.strip() for p in key.split("."))
    if not all(names):
        raise BadInput(f"{where}{key!r} is not a field path such as section.field")
    fields = _fields(cfg)
    if names[0] == root and root not in fields and len(names) > 1:
        names = names[1:]
    if names[0] not in fields:
        matches = [s for s in sections(cfg) if s[-1] == names[0] and len(s) > 1]
        if len(matches) == 1:
            names = matches[0] + names[1:]
        elif len(matches) > 1:
            shown = ", ".join(".".join(m) for m in matches)
            raise BadInput(f"{where}section {names[0]!r} is ambiguous; write one of: {shown}")
        else:
            secs = ", ".join(".".join(s) for s in sections(cfg))
            raise BadInput(f"{where}{root} has no field or section {names[0]!r}; fields: {_names(cfg)}"
                           + (f"; sections: {secs}" if secs else ""))
    obj = cfg
    for i, name in enumerate(names):
        here = ".".join(names[:i]) or root
        if dataclasses.is_dataclass(obj):
            if name not in _fields(obj):
                raise BadInput(f"{where}{here} has no field {name!r}; choose from: {_names(obj)}")
            obj = getattr(obj, name)
        elif isinstance(obj, dict) and i == len(names) - 1:
            return names
        else:
            raise BadInput(f"{where}{here} is a value, not a section; set it as {here}=...")
    if dataclasses.is_dataclass(obj):
        raise BadInput(f"{where}{'.'.join(names)} is a section; set one of its fields: {_names(obj)}")
    return names


def _owner(cfg, names: tuple[str, ...]):
    obj = cfg
    for name in names[:-1]:
        obj = getattr(obj, name)
    return obj


def _field_info(owner, name: str):
    return _hints(type(owner))[name], _fields(owner)[name].metadata


def _label(names: tuple[str, ...], root: str) -> str:
    """How an error names a field: its path, a top-level field with the root in front
    (``train.seed``: a bare ``seed`` would be a terrain parameter)."""
    return ".".join((root, *names) if len(names) == 1 and root else names)


def set_text(cfg, names: tuple[str, ...], text: str, where: str = "", root: str = "") -> None:
    """Set the field at ``names`` from a ``--set`` text."""
    owner = _owner(cfg, names)
    path = _label(names, root)
    if isinstance(owner, dict):  # a dict[str, str] field: one key
        owner[names[-1]] = text
        return
    hint, meta = _field_info(owner, names[-1])
    if typing.get_origin(_is_optional(hint)[1]) is dict:
        raise BadInput(f"{where}{path} takes its keys one at a time: {path}.KEY=VALUE")
    setattr(owner, names[-1], parse_text(hint, text, path, meta, where))


def set_value(cfg, path: str, value) -> None:
    """Set the field at dotted ``path`` to an already typed ``value`` (an explicit CLI flag)."""
    names = tuple(path.split("."))
    setattr(_owner(cfg, names), names[-1], copy.deepcopy(value))


def apply_dict(cfg, data, where: str = "", prefix: tuple[str, ...] = (), root: str = "") -> None:
    """Lay the (partial) mapping ``data`` over ``cfg``: nested mappings into sections, every value
    checked against its field; unknown keys refused."""
    here = ".".join(prefix)
    if not isinstance(data, dict):
        raise BadInput(f"{where}{here or 'the file'} needs a JSON object with fields {_names(cfg)}, got {data!r}")
    fields = _fields(cfg)
    for key, value in data.items():
        if key not in fields:
            raise BadInput(f"{where}{here or 'the top level'} has no field {key!r}; choose from: {_names(cfg)}")
        current = getattr(cfg, key)
        path = prefix + (key,)
        if dataclasses.is_dataclass(current):
            apply_dict(current, value, where, path, root)
        else:
            hint, meta = _field_info(cfg, key)
            setattr(cfg, key, check_json(hint, value, _label(path, root), meta, where))


def read_json(path: str | Path) -> Any:
    """The JSON document in ``path``; a missing or unreadable file is a one-line :class:`BadInput`."""
    p = Path(path)
    if p.is_dir():
        raise BadInput(f"--config {p} is a folder; give the JSON file a run wrote")
    try:
        text = p.read_text()
    except OSError as exc:
        raise BadInput(f"--config {p}: {exc.strerror or exc}") from None
    try:
        return json.loads(text)
    except ValueError as exc:
        raise BadInput(f"--config {p} is not JSON ({exc})") from None


def render(doc) -> str:
    """A config (or a dict holding configs) as the indented JSON a run writes."""
    def plain(x):
        if dataclasses.is_dataclass(x):
            return plain(dataclasses.asdict(x))
        if isinstance(x, dict):
            return {k: plain(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [plain(v) for v in x]
        return x

    text = json.dumps(plain(doc), indent=2)
    # lists of plain values on one line: [128, 128, 64]
    text = re.sub(r"\[[^\[\]{}]*\]", lambda m: json.dumps(json.loads(m.group(0))), text)
    return text + "\n"


def resolve(base, *, root: str, config: str | Path | None = None, flags: dict[str, Any] | None = None,
            sets: list[str] | None = None, wrap: str | None = None, ignore: tuple[str, ...] = (),
            terrain_field: str | None = None, derived: dict[str, str] | None = None):
    """``base`` (defaults and preset) with, in order, the ``config`` file, the explicit ``flags``
    (dotted path -> typed value) and the ``--set`` items laid over it, then :func:`validate`\\ d.

    Args:
        root: the command's name (``train``), accepted as the first part of a path.
        wrap: the file holds the config under this top-level key (``train.json``: ``"train"``);
            ``ignore``: other top-level keys it may hold (derived, not read back).
        terrain_field: the ``dict[str, str]`` field that a ``--set`` key without a dot goes to
            (a terrain parameter); without one such a key names a top-level field.
        derived: paths the command sets itself from another field or flag (path -> that one), refused
            in ``--set``; a path also covers every field under it (a section, a dict's keys),
            the longest one given decides.

    Returns a new config; ``base`` is not changed.
    """
    cfg = copy.deepcopy(base)
    if config is not None:
        doc = read_json(config)
        where = f"--config {config}: "
        if wrap is not None:
            if not isinstance(doc, dict) or wrap not in doc:
                raise BadInput(f"{where}not a kresl {root} configuration (no {wrap!r} at the top)")
            extra = set(doc) - {wrap, *ignore}
            if extra:
                raise BadInput(f"{where}unknown top-level key {sorted(extra)[0]!r}; choose from: "
                               f"{', '.join([wrap, *ignore])}")
            doc = doc[wrap]
        apply_dict(cfg, doc, where, root=root)
    for path, value in (flags or {}).items():
        set_value(cfg, path, value)
    for item in sets or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        where = f"--set {item}: "
        if not sep or not key:
            raise BadInput(f"--set expects key=value (section.field=value), got {item!r}")
        if "." not in key and terrain_field is not None:
            names = tuple(terrain_field.split(".")) + (key,)
        else:
            names = find_path(cfg, key, root, where)
        dotted = ".".join(names)
        source = owned_by(derived, names)
        if source is not None:
            raise BadInput(f"{where}{dotted} follows {source}; set {source} instead")
        set_text(cfg, names, text, where, root)
    validate(cfg, root=root)
    return cfg


def owned_by(derived: dict[str, str] | None, names: tuple[str, ...]) -> str | None:
    """What sets the field at ``names`` according to ``derived`` (see :func:`resolve`): the entry of
    the longest path that is ``names`` or lies above it; None where the field is free."""
    for k in range(len(names), 0, -1):
        source = (derived or {}).get(".".join(names[:k]))
        if source is not None:
            return source
    return None


def format_text(value) -> str:
    """A typed field value as the ``--set`` text that :func:`parse_text` reads back to it
    (floats by ``repr``, so exactly)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple):
        return ",".join(format_text(v) for v in value)
    return str(value)


def diff_sets(cfg, base, prefix: str = "") -> list[str]:
    """The ``--set`` items (``prefix`` + path ``=value``) that turn ``base`` into ``cfg``: one per
    leaf field that differs (a ``dict`` field one per key that differs or is new; a removed key
    cannot be written as a ``--set`` and raises ValueError)."""
    items = []
    for path, owner, _, _ in walk(base):
        a, b = getattr(_owner(cfg, path), path[-1]), getattr(owner, path[-1])
        key = prefix + ".".join(path)
        if isinstance(b, dict):
            if set(b) - set(a):
                raise ValueError(f"{key}: keys {sorted(set(b) - set(a))} removed")
            items += [f"{key}.{k}={v}" for k, v in a.items() if b.get(k) != v]
        elif a != b or type(a) is not type(b):
            items.append(f"{key}={format_text(a)}")
    return items


def explicit(ctx, **params) -> dict[str, Any]:
    """Those of ``params`` (name=value) given on the command line of the running command, not left
    at their default; ``ctx`` is the command's ``typer.Context`` (None: all of them)."""
    if ctx is None:
        return dict(params)
    return {k: v for k, v in params.items() if ctx.get_parameter_source(k) is not None
            and ctx.get_parameter_source(k).name not in ("DEFAULT", "DEFAULT_MAP")}


# ----------------------------------------------------------------------------------------------
# the options every command shares
# ----------------------------------------------------------------------------------------------


def config_option():
    """``--config FILE``."""
    import typer

    return typer.Option(None, "--config", help="Start from this config file (the JSON a run writes beside its "
                        "outputs); flags and --set apply on top")


def set_option(terrain: bool = False):
    """``--set section.field=value`` (repeatable)."""
    import typer

    extra = "; a key without a dot is a terrain parameter (e.g. rise=0.05)" if terrain else ""
    return typer.Option(None, "--set", help="Override any config field: section.field=value (repeatable; "
                        f"--show-config lists them){extra}")


def show_option():
    """``--show-config``."""
    import typer

    return typer.Option(False, "--show-config", help="Print the resolved config (defaults, preset, --config, "
                        "flags, --set) as JSON and exit without running")


def show(doc) -> None:
    """Print ``doc`` as JSON on stdout and end the command (exit 0)."""
    import typer

    typer.echo(render(doc), nl=False)
    raise typer.Exit(code=0)


def peek(path, *keys: str):
    """``doc[keys[0]][keys[1]]...`` of a JSON file, or None where it is not there (to pick the
    preset a file was run with before the file is read for real)."""
    try:
        doc = json.loads(Path(path).read_text())
        for k in keys:
            doc = doc[k]
        return doc
    except (OSError, ValueError, KeyError, TypeError):
        return None
