"""Compile every numba kernel of the cell into numba's cache, ahead of any run.

numba compiles a kernel on its first call and caches it beside its source; a fresh
checkout has no cache, so the first call of each would take 0.1-2 s, inside a 1 kHz loop
or a bench worker. `scripts/setup` runs this once (`python -m handover.kernels`); after
it, a process loads each kernel from the cache in milliseconds.
"""

from __future__ import annotations

import sys

import numpy as np


def compile_ahead() -> None:
    """Call each kernel once, with the argument types the cell calls it with."""
    from services.controller.core import compile_ahead as controller_kernels
    from services.headset_bridge.core import load_kernels as bridge_kernels
    from services.simbot.person import SimulatedPerson
    from services.simbot.safety import FAR_M
    from shared.params import SimbotParams

    controller_kernels()  # the 1 kHz tick and the torque limiter
    bridge_kernels()  # a hand frame's path
    person = SimulatedPerson.build(SimbotParams(), "banana", "still", 0)  # the reflexes
    person.scene.clearance(FAR_M)  # the safety meter's geometry
    person.scene.distance_to_hand(np.zeros(3))


def main() -> int:
    compile_ahead()
    return 0


if __name__ == "__main__":
    sys.exit(main())
