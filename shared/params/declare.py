"""How a VMC component declares what the 1 kHz tick reads of its parameters and writes of
its results: one `Declaration` on its parameters' class (`KERNEL`), from which
shared.components derives the tick's parameter slots, its output layout, the
diagnostics' parts and the recording's plots (docs/architecture.md, "a new VMC
component")."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

NAME = "{name}"  # a part named after the ControllerParams field that holds the component


@dataclass(frozen=True)
class Part:
    """A quantity the tick writes: its name (the TickOutput attribute and the diagnostics'
    part; NAME: the component's field name), shape, unit and meaning. `plot`: its plot
    in the recording ("force/spring_main" lands at /plots/force/spring_main; "" none),
    `reduce`: what is plotted ("values", or "norm": |row| of each row), `series`: the
    plotted series' names."""

    name: str
    shape: tuple[int, ...]
    unit: str
    doc: str
    plot: str = ""
    reduce: str = "values"
    series: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.reduce not in ("values", "norm"):
            raise ValueError(f"part {self.name}: reduce {self.reduce!r} is values or norm")

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=int))


# A law computed after the compiled tick, in Python: (the component's parameters, joints q,
# rates dq (rad/s), the TCP's Jacobian (6, 7)) -> joint torques (7,) added to the request.
PythonLaw = Callable[[object, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Declaration:
    """What the tick reads of a component and writes for it.

    slots: its parameters the compiled tick reads, by field name, in order (a component
    with `enabled = false` gets zeros, `enabled` itself packs as 1.0 or 0.0); parts: what
    it writes (Part). law: for a component prototyped in Python, its joint torque law
    (PythonLaw), run after the compiled tick and written to its one (7,) part; None for
    the compiled components, whose law the tick calls (services.controller.kernel)."""

    slots: tuple[str, ...] = ()
    parts: tuple[Part, ...] = ()
    law: PythonLaw | None = None

PAIRS = ("left finger", "right finger", "hand base")  # the three gripper-target pairs
JOINTS = tuple(f"joint {i}" for i in range(1, 8))
