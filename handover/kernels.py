"""Compile every numba kernel of the cell into numba's cache, ahead of any run.

numba compiles a kernel on its first call and caches it beside its source; a fresh
checkout has no cache, so the first call of each would take 0.1-2 s, inside a 1 kHz loop
or a bench worker. `scripts/setup` runs this once (`python -m handover.kernels`); after
it, a process loads each kernel from the cache in milliseconds.
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np


def controller_kernels() -> None:
    """The 1 kHz tick (both profiles' shapes) and the torque limiter."""
    from services.controller.core import compile_ahead

    compile_ahead()


def other_kernels() -> None:
    """A hand frame's path through the bridge; simbot's reflexes and the safety meter's
    geometry."""
    from services.headset_bridge.core import load_kernels
    from services.simbot.person import SimulatedPerson
    from services.simbot.safety import FAR_M
    from shared.params import SimbotParams

    load_kernels()
    person = SimulatedPerson.build(SimbotParams(), "banana", "still", 0)  # the reflexes
    person.scene.clearance(FAR_M)
    person.scene.distance_to_hand(np.zeros(3))


def compile_ahead() -> None:
    """Call each kernel once, with the argument types the cell calls it with: the
    controller's in a second process (most of the compile time; they share no kernel),
    started afresh rather than forked from one that has loaded BLAS's threads."""
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        controller = pool.submit(controller_kernels)
        other_kernels()
        controller.result()


def main() -> int:
    compile_ahead()
    return 0


if __name__ == "__main__":
    sys.exit(main())
