"""The Zenoh bus: its configuration (config), what a service reads and writes on it (io),
and the process around a service (process). shared.node builds services on these."""

from shared.bus.config import (
    DEFAULT_ENDPOINT,
    BusConfig,
    add_bus_arguments,
    bus_from_args,
    load_bus_config,
    open_session,
    zenoh_config,
)
from shared.bus.io import (
    Counters,
    Events,
    Health,
    Idle,
    Inbox,
    Outlet,
    Periodic,
    Publisher,
    declare,
    publisher,
)
from shared.bus.process import (
    enter_realtime,
    quiet_garbage_collector,
    run_service,
    setup_logging,
    stop_on_signals,
    wait_for_services,
)

__all__ = [
    "DEFAULT_ENDPOINT", "BusConfig", "Counters", "Events", "Health", "Idle", "Inbox",
    "Outlet", "Periodic", "Publisher", "add_bus_arguments", "bus_from_args", "declare",
    "enter_realtime", "load_bus_config", "open_session", "publisher", "quiet_garbage_collector",
    "run_service", "setup_logging", "stop_on_signals", "wait_for_services", "zenoh_config",
]
