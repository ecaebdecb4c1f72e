"""Terrain registry: name -> builder class, and ``--set key=value`` parsing into typed parameters."""

from __future__ import annotations

import dataclasses
import math
import typing

from .base import BadInput, Terrain
from .bumps import Bumps
from .flat import Flat
from .perlin import Perlin
from .seesaw import Seesaw
from .sinusoidal import Sinusoidal
from .stairs import Stairs
from .tabletop import Tabletop
from .training_mix import TrainingMix

TERRAINS: dict[str, type[Terrain]] = {
    cls.name: cls for cls in (Flat, Bumps, Perlin, Sinusoidal, Stairs, Seesaw, Tabletop, TrainingMix)
}
"""Every terrain by name."""


def _parse_value(terrain: str, key: str, text: str, kind: type):
    s = text.strip()
    if kind is int:
        try:
            return int(s)
        except ValueError:
            try:
                f = float(s)
            except ValueError:
                f = math.nan
            if math.isfinite(f) and f == int(f):
                return int(f)
            raise BadInput(f"{terrain}: {key} needs an integer, got {text!r}") from None
    if kind is float:
        try:
            v = float(s)
        except ValueError:
            raise BadInput(f"{terrain}: {key} needs a number, got {text!r}") from None
        if not math.isfinite(v):
            raise BadInput(f"{terrain}: {key} needs a finite number, got {text!r}")
        return v
    raise BadInput(f"{terrain}: {key} cannot be set from the command line")  # pragma: no cover


def parse_overrides(cls: type[Terrain], overrides: dict[str, str] | None):
    """A ``cls.Params`` with the string ``overrides`` parsed into its field types.

    Raises:
        BadInput: a key the terrain does not have, or a value that is not a number (an integer for
            int fields), with a one-line message.
    """
    hints = typing.get_type_hints(cls.Params)
    names = [f.name for f in dataclasses.fields(cls.Params)]
    values = {}
    for key, text in (overrides or {}).items():
        if key not in names:
            raise BadInput(f"{cls.name} has no parameter {key!r}; it has: {', '.join(names)}")
        values[key] = _parse_value(cls.name, key, str(text), hints[key])
        if key == "seed":  # one rule for every seed
            from kresl_warp.checks import seed

            seed(values[key], f"{cls.name}: seed")
    return cls.Params(**values)


def make_terrain(name: str, overrides: dict[str, str] | None = None) -> Terrain:
    """Build the terrain ``name`` with ``--set``-style string ``overrides`` (e.g. ``{"rise": "0.05"}``).

    Raises:
        BadInput: unknown name, unknown key, non-numeric value, or a value out of range.
    """
    cls = TERRAINS.get(name)
    if cls is None:
        raise BadInput(f"unknown terrain {name!r}; choose from: {', '.join(TERRAINS)}")
    return cls(parse_overrides(cls, overrides))


def parse_set_options(items: list[str] | None) -> dict[str, str]:
    """``["key=value", ...]`` -> ``{"key": "value"}``; raises :class:`BadInput` on a missing ``=``."""
    out: dict[str, str] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise BadInput(f"--set expects key=value, got {item!r}")
        out[key] = value
    return out
