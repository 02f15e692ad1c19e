"""simbot's watchdog counts the robot's own ticks, as the Franka counts missed packets: a
host that deschedules the simulator never trips it, and no burst of catch-up ticks runs
more than 20 of them on one command. The realtime node on an in-process bus, its ticks
called one by one."""

from __future__ import annotations

import time

import numpy as np

from services.simbot.node import SimbotService
from shared import messages as m
from shared.bus import publisher
from shared.bus.local import LocalBus
from shared.params import SimbotParams
from shared.topics import Topics

WATCHDOG_TICKS = 20  # SimbotParams.watchdog_s at its 1 ms timestep


def commanded_node() -> tuple[SimbotService, np.ndarray]:
    """A realtime simbot that has taken one command (gravity, so the arm stays put)."""
    bus, topics = LocalBus(), Topics("watchdog")
    node = SimbotService(bus, topics, SimbotParams(), "realtime")
    node._publish_state(node.robot.time)
    tau = np.full(7, 0.5)
    publisher(bus, topics, "torque_command").put(
        m.TorqueCommand(stamp=node.robot.time, seq=node.seq, tau=tau).encode())
    assert node.take_commands() is not None
    return node, tau


def ticks_on_the_command(node: SimbotService, tau: np.ndarray, pause_s: float = 0.0) -> int:
    """Ticks that applied the command before the arm held (the host pausing before each)."""
    for tick in range(10 * WATCHDOG_TICKS):
        time.sleep(pause_s)
        node._commanded_tick()
        if node.last_state.holding:
            return tick
        assert np.allclose(node.last_state.tau, tau)
    raise AssertionError("the watchdog never held the arm")


def test_the_watchdog_holds_the_arm_after_20_ticks_on_one_command():
    node, tau = commanded_node()
    assert ticks_on_the_command(node, tau) in (WATCHDOG_TICKS, WATCHDOG_TICKS + 1)
    assert node.last_state.holding
    node._commanded_tick()
    assert node.last_state.holding  # until a fresh command comes


def test_a_host_that_deschedules_the_simulator_never_trips_the_watchdog():
    # 30 ms of wall time before each tick: every command is older than 20 ms on the
    # host's clock, yet the robot ran only its own ticks on it.
    node, tau = commanded_node()
    assert ticks_on_the_command(node, tau, pause_s=0.030) in (WATCHDOG_TICKS,
                                                              WATCHDOG_TICKS + 1)
