"""Two machines on one host: network namespaces joined by veth pairs (root only).

    robot   10.77.N.1 --veth-- 10.77.N.2   laptop
    robot   10.78.N.1 --veth-- 10.78.N.2   this test's own namespace (to watch the robot)

(N drawn per instance from those no address here is in, so that what a killed run left
behind does not clash: its 10.78.N.2 end stays in this namespace.)

`cut()` takes the robot-laptop link down (`ip link set DEV down`), `heal()` brings it back;
everything is removed on exit.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import uuid


def available() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    return None


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def _free_subnet() -> int:
    """An N for which no address here (`ip -4 -o addr`) is in 10.77.N.0/24 or 10.78.N.0/24."""
    out = subprocess.run(["ip", "-4", "-o", "addr"], check=True, capture_output=True,
                         text=True).stdout
    used = {int(n) for n in re.findall(r"\binet 10\.7[78]\.(\d+)\.", out)}
    free = [n for n in range(1, 255) if n not in used]
    if not free:
        raise RuntimeError("every 10.77.N and 10.78.N subnet is in use: "
                           "remove the hr-* namespaces and wt* links left behind")
    return random.choice(free)


class TwoMachines:
    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:6]
        n = _free_subnet()
        self.robot_ip, self.laptop_ip = f"10.77.{n}.1", f"10.77.{n}.2"
        self.watch_robot_ip, self.watch_ip = f"10.78.{n}.1", f"10.78.{n}.2"
        self.robot, self.laptop = f"hr-robot-{tag}", f"hr-laptop-{tag}"
        self.link = (f"vr{tag}", f"vl{tag}")  # the robot's and the laptop's ends
        self.watch = (f"wr{tag}", f"wt{tag}")  # the robot's end, this namespace's end

    def __enter__(self) -> TwoMachines:
        try:
            for ns in (self.robot, self.laptop):
                _ip("netns", "add", ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            self._pair(self.link, self.robot, self.robot_ip, self.laptop, self.laptop_ip)
            self._pair(self.watch, self.robot, self.watch_robot_ip, None, self.watch_ip)
        except BaseException:
            self.__exit__()
            raise
        return self

    @staticmethod
    def _pair(names, ns_a: str, ip_a: str, ns_b: str | None, ip_b: str) -> None:
        a, b = names
        _ip("link", "add", a, "type", "veth", "peer", "name", b)
        _ip("link", "set", a, "netns", ns_a)
        _ip("-n", ns_a, "addr", "add", f"{ip_a}/24", "dev", a)
        _ip("-n", ns_a, "link", "set", a, "up")
        if ns_b is not None:
            _ip("link", "set", b, "netns", ns_b)
        where = ["-n", ns_b] if ns_b is not None else []
        _ip(*where, "addr", "add", f"{ip_b}/24", "dev", b)
        _ip(*where, "link", "set", b, "up")

    def cut(self) -> None:
        _ip("-n", self.laptop, "link", "set", self.link[1], "down")

    def heal(self) -> None:
        _ip("-n", self.laptop, "link", "set", self.link[1], "up")

    def __exit__(self, *exc) -> None:
        for ns in (self.robot, self.laptop):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", self.watch[1]], capture_output=True)
