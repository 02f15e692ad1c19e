"""The VMC components as the 1 kHz tick sees them, derived from their declarations
(shared.params.declare): the parameter vector's slots and its packing, and the layout of
the tick's output buffer, which the controller's TickOutput, its diagnostics and the
recorder all read through.

A layout is, in order: the parts of ControllerParams and its components (fixed offsets,
which the compiled tick has as constants), the spheres' forces and centres and the
repelled points (their counts are the controller's), then the parts of any component a
ControllerParams subclass adds (a component prototyped in Python).
"""

from __future__ import annotations

import dataclasses
import functools
import typing
import zlib
from dataclasses import dataclass

import numpy as np

from shared import messages as m
from shared.params import ControllerParams
from shared.params.declare import Declaration, Part


@dataclass(frozen=True)
class Declared:
    """A component in a ControllerParams class: its field ("" for the layer itself), its
    declaration and its parts with their names resolved."""

    field: str
    declaration: Declaration
    parts: tuple[Part, ...]

    def params(self, controller: ControllerParams):
        return getattr(controller, self.field) if self.field else controller


@functools.cache
def declared(cls: type = ControllerParams) -> tuple[Declared, ...]:
    """The layer, then every field of `cls` whose type declares KERNEL, in field order."""
    hints = typing.get_type_hints(cls)
    found = [("", cls.KERNEL)]
    found += [(f.name, hints[f.name].KERNEL) for f in dataclasses.fields(cls)
              if isinstance(getattr(hints[f.name], "KERNEL", None), Declaration)]
    return tuple(Declared(name, d, tuple(_named_after(p, name) for p in d.parts))
                 for name, d in found)


def _named_after(part: Part, field: str) -> Part:
    """The part with NAME in its name and plot replaced by the component's field."""
    return dataclasses.replace(part, name=part.name.format(name=field),
                               plot=part.plot.format(name=field))


@functools.cache
def slot_names(cls: type = ControllerParams) -> tuple[str, ...]:
    """The parameter vector's slots: "lost_damping", ..., "spring_main.k", ..."""
    return tuple(f"{c.field}.{s}" if c.field else s
                 for c in declared(cls) for s in c.declaration.slots)


def slot(name: str) -> int:
    """A slot's index in ControllerParams' parameter vector."""
    return slot_names().index(name)


def pack(controller: ControllerParams) -> np.ndarray:
    """The parameter vector: each declared slot's value (a component switched off by
    `enabled = false` packs zeros; `enabled` packs as 1.0)."""
    values = []
    for c in declared(type(controller)):
        params = c.params(controller)
        on = getattr(params, "enabled", True)
        values += [float(getattr(params, s)) if on else 0.0 for s in c.declaration.slots]
    return np.array(values, dtype=float)


@dataclass(frozen=True)
class TickLayout:
    """Where each part sits in a tick's output buffer: name -> (slice, shape)."""

    parts: dict[str, tuple[slice, tuple[int, ...]]]
    size: int
    n_rep: int
    n_tips: int
    identity: int  # a digest of the parts' names, shapes and order, to check a reader's

    def view(self, values: np.ndarray, name: str) -> np.ndarray | float:
        """The part `name` of a buffer, shaped (a float for a scalar part)."""
        part, shape = self.parts[name]
        return float(values[part.start]) if shape == () else values[part].reshape(shape)


def _place(parts: dict, start: int, named: list[tuple[str, tuple[int, ...]]]) -> int:
    for name, shape in named:
        if name in parts:
            raise ValueError(f"two components write a part named {name!r}")
        size = int(np.prod(shape, dtype=int))
        parts[name] = (slice(start, start + size), shape)
        start += size
    return start


def _named(items) -> list[tuple[str, tuple[int, ...]]]:
    return [(p.name, p.shape) for c in items for p in c.parts]


@functools.cache
def tick_layout(cls: type = ControllerParams, n_rep: int = 0, n_tips: int = 2) -> TickLayout:
    """The output layout of a tick of a `cls` controller with n_rep spheres and n_tips
    repelled points."""
    base = {c.field for c in declared(ControllerParams)}
    parts: dict = {}
    end = _place(parts, 0, _named(c for c in declared(cls) if c.field in base))
    end = _place(parts, end, [("repulsor_forces", (n_rep, 3)),
                              ("repulsor_centres", (n_rep, 3)), ("tips", (n_tips, 3))])
    end = _place(parts, end, _named(c for c in declared(cls) if c.field not in base))
    described = ";".join(f"{name}{shape}" for name, (_, shape) in parts.items())
    return TickLayout(parts, end, n_rep, n_tips, zlib.crc32(described.encode()))


def offset(name: str) -> int:
    """Where a fixed part of ControllerParams' layout starts (the compiled tick's
    constants)."""
    return tick_layout().parts[name][0].start


FIXED = offset("repulsor_forces")  # the fixed parts' size: the spheres' forces start here


def plotted(cls: type = ControllerParams) -> tuple[Part, ...]:
    """Every part that has a plot in the recording."""
    return tuple(p for c in declared(cls) for p in c.parts if p.plot)


def diagnostics_layout(d: m.ControllerDiagnostics,
                       cls: type = ControllerParams) -> TickLayout:
    """The layout of a diagnostics message's values, as `cls`'s components lay them out;
    MessageError when the sender laid them out otherwise (another version of them)."""
    layout = tick_layout(cls, d.n_repulsors, d.n_tips)
    if layout.identity != d.layout or layout.size != len(d.values):
        raise m.MessageError(
            f"ControllerDiagnostics: values laid out as {d.layout:#010x} ({len(d.values)} "
            f"values), this reader's components as {layout.identity:#010x} ({layout.size}):"
            " the controller runs another version of them")
    return layout


def diagnostics(layout: TickLayout, values: np.ndarray, **fields) -> m.ControllerDiagnostics:
    """A diagnostics message of a tick's buffer, with its other fields (stamp, seq, tau,
    alpha, compute_us, tracking, clipped)."""
    return m.ControllerDiagnostics(values=values, n_repulsors=layout.n_rep,
                                   n_tips=layout.n_tips, layout=layout.identity, **fields)


def buffer(layout: TickLayout, **parts) -> np.ndarray:
    """A tick's buffer with the given parts set and zeros elsewhere (tests and tools)."""
    values = np.zeros(layout.size)
    for name, value in parts.items():
        part, _ = layout.parts[name]
        values[part] = np.ravel(value)
    return values
