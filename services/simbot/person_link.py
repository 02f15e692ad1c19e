"""The simulated person's side of simbot's loop: the gripper module's reports the person
reacts to, the headset datagrams it sends, the verdict it publishes and, with
--handovers, the next handover.

A mixin of services.simbot.node.SimbotService, on whose state it works: the person, the
robot, params, timing, wait_for, seq, idle, counters, events, the module inbox, the
outcome publisher and the headset socket (or in process, its sink) are the service's."""

from __future__ import annotations

import time

import numpy as np

from shared import messages as m


class PersonLink:
    """simbot's steps with a simulated person (see the module docstring)."""

    def _person_before(self, t: float) -> None:
        synced = self.timing == "lockstep" and "gripper" in self.wait_for
        for state in self._module_states(t):
            if state.phase in ("active", "closing"):
                self.person.notify(f"gripper_{state.phase}", t)
            self.person.ask(state.request, t)
        # The module's commands come before its state report on the same link: once the
        # reports up to the previous tick are here, so are the commands.
        self._apply_gripper_commands(t - 0.5 * self.params.timestep if synced else None)
        for datagram in self.person.before_step(t):
            if self.headset_sink is not None:
                self.headset_sink(datagram)
            elif self.headset_udp is not None:
                if self._sealer is not None:
                    datagram = self._sealer.seal(datagram)
                self._udp.sendto(datagram, self.headset_udp)
                self.headset_sent += 1

    def _module_states(self, t: float) -> list[m.GripperModuleState]:
        """The gripper module's reports the person reacts to before the step at t.

        In lockstep with the module among --wait-for, exactly those it made for the
        states before t (waiting for them): the same reaction at the same tick in every
        run. Otherwise whatever has arrived.
        """
        self._module_pending += self.inbox_module.drain()
        if not (self.timing == "lockstep" and "gripper" in self.wait_for) or self.seq == 0:
            out, self._module_pending = self._module_pending, []
            return out
        upto = t - self.params.timestep * 0.5
        pending = self._module_pending
        if not pending or pending[-1].stamp < upto:  # else the newest is here: no wait
            self._await_module_state(upto)
        out = [s for s in self._module_pending if s.stamp <= upto]
        self._module_pending = [s for s in self._module_pending if s.stamp > upto]
        return out

    def _await_module_state(self, upto: float) -> None:
        deadline = time.monotonic() + self.params.lockstep_timeout_s
        while not any(s.stamp >= upto for s in self._module_pending):
            if time.monotonic() > deadline:
                self.counters.add("sync_timeout.gripper_module")
                break
            self.idle()
            self._module_pending += self.inbox_module.drain()

    def _person_after(self, t: float, stamp: float) -> None:
        """After the step at simulation time t; what it publishes is stamped `stamp` (the
        cell's clock: the wall clock in realtime, t in lockstep)."""
        outcome = self.person.after_step(t)
        if outcome.done and not self._outcome_sent:
            self._outcome_sent = True
            p = self.person
            self.pub_outcome.put(m.HandoverOutcome(
                stamp=stamp, object=p.object.name, motion=p.motion.kind, seed=p.seed,
                success=outcome.success, failure=outcome.failure or "",
                t_a=-1.0 if outcome.t_a is None else outcome.t_a,
                released=outcome.released))
            verdict = "success" if outcome.success else \
                f"failure ({outcome.failure}: {outcome.reason})"
            self.events.emit(stamp, "handover_" + ("success" if outcome.success else "failure"),
                        "info" if outcome.success else "warning",
                        f"{p.object.name}: {verdict} at t={t:.2f} s, t_a={outcome.t_a}")
            if outcome.failure == "reflex":  # the arm is braked until the next handover
                self.counters.add("reflexes")
                self.events.emit(stamp, "reflex", "error", f"the arm stopped: {outcome.reason}")
            self._verdict_t = t
        elif self._verdict_t is not None and self.handovers_left > 0 \
                and t - self._verdict_t >= self.between_s:
            self._next_handover(t, stamp)

    def _next_handover(self, t: float, stamp: float) -> None:
        """The arm back at its start, fingers open, the object in the person's hand."""
        self.handovers_left -= 1
        self._verdict_t = None
        self._outcome_sent = False
        self.robot.return_to(np.array(self.params.start_q), self.params.start_width)
        self.person.restart(t, self.person.seed + 1)
        if self.controller is not None:
            self.controller.reset()  # a new session for the hosted stack: it arms again
        self.counters.add("handovers_started")
        self.events.emit(stamp, "handover_next", "info",
                         f"{self.person.object.name}: the next handover (seed "
                         f"{self.person.seed}, {self.handovers_left} more after it)")
