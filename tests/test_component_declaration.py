"""A VMC component declared once (shared.params.declare): its slots, its parts in the tick,
the diagnostics and the recording all come from its declaration."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import pytest
import rerun as rr
import rerun.chunk as rc

from services.controller.core import VmcController
from services.recorder.core import Scale, SessionRecorder
from shared import components as table
from shared import messages as m
from shared.catalog import load_catalog
from shared.params import ControllerParams, load_profile
from shared.params.declare import JOINTS, Declaration, Part
from shared.robot import READY_Q


def _toy_law(params: ToyBrakeParams, q, dq, jac) -> np.ndarray:
    return -params.gain * dq


@dataclass(frozen=True)
class ToyBrakeParams:
    """A toy joint brake prototyped in Python: tau = -gain dq (Nm s/rad)."""

    gain: float = 2.0
    KERNEL: ClassVar = Declaration(("gain",), (
        Part("toy_brake", (7,), "Nm", "the toy brake's torques", "joint_space/toy_brake",
             series=JOINTS),), law=_toy_law)


@dataclass(frozen=True)
class ToyControllerParams(ControllerParams):
    toy: ToyBrakeParams = field(default_factory=ToyBrakeParams)


def _params() -> tuple[ControllerParams, ToyControllerParams]:
    base = load_profile("authoritative").controller
    fields = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
    return base, ToyControllerParams(**fields, toy=ToyBrakeParams(gain=2.5))


DQ = np.array([0.1, -0.2, 0.3, 0.0, 0.05, -0.1, 0.2])


def _tick(params: ControllerParams):
    return VmcController(params).step(READY_Q, DQ, 0.08, None, False, 0.1, 0.0, False)


def test_a_toy_component_is_in_the_slots_and_the_tick():
    base, toy = _params()
    assert table.slot_names(ToyControllerParams)[-1] == "toy.gain"
    assert table.slot_names(ToyControllerParams)[:-1] == table.slot_names()
    assert table.pack(toy)[-1] == 2.5
    plain, with_toy = _tick(base), _tick(toy)
    assert with_toy.part("toy_brake") == pytest.approx(-2.5 * DQ)
    # Its torques join the request; everything else is the plain controller's.
    assert with_toy.tau_request == pytest.approx(plain.tau_request - 2.5 * DQ)
    assert np.array_equal(with_toy.joint_damping, plain.joint_damping)
    assert with_toy.layout.size == plain.layout.size + 7


def test_a_toy_component_is_in_the_diagnostics_and_only_its_reader_reads_them():
    _, toy = _params()
    out = _tick(toy)
    sent = table.diagnostics(out.layout, out.values, stamp=1.0, seq=10, tau=np.zeros(7),
                             alpha=0.1, compute_us=5.0, tracking=False, clipped=False)
    d = m.ControllerDiagnostics.decode(sent.encode())
    layout = table.diagnostics_layout(d, ToyControllerParams)
    assert layout.view(d.values, "toy_brake") == pytest.approx(-2.5 * DQ)
    assert layout.view(d.values, "energy") == out.energy
    # A reader whose components lay the buffer out otherwise says so, rather than misread.
    with pytest.raises(m.MessageError, match="another version"):
        table.diagnostics_layout(d)


def test_a_toy_component_is_plotted_in_the_recording(tmp_path):
    _, toy = _params()
    out = tmp_path / "toy.rrd"
    rec = rr.RecordingStream("component-declaration")
    rec.save(str(out))
    core = SessionRecorder(rec, "lockstep", Scale(70.0, 0.1, 0.15, 0.02, (0.06,)),
                           load_catalog(), components=ToyControllerParams)
    core.log_static()
    tick = _tick(toy)
    for k in range(3):
        core.record("diagnostics", table.diagnostics(
            tick.layout, tick.values, stamp=0.01 * k, seq=10 * k, tau=np.zeros(7), alpha=0.1,
            compute_us=5.0, tracking=False, clipped=False), 0.0)
    core.flush()
    rec.flush()
    rec.disconnect()
    rows, names, plotted = [], [], set()
    for chunk in rc.RrdReader(out).stream():
        plotted.add(chunk.entity_path)
        if chunk.entity_path != "/plots/joint_space/toy_brake":
            continue
        batch = chunk.to_record_batch()
        if chunk.is_static:
            names += batch.column("SeriesLines:names").to_pylist()[0]
        else:
            rows += batch.column("Scalars:scalars").to_pylist()
    # Every component's plots, the toy's and the others', where they declare them.
    assert {f"/plots/{p.plot}" for p in table.plotted(ToyControllerParams)} <= plotted
    assert "/plots/force/spring_snap" in plotted
    assert names == list(JOINTS)
    assert rows and np.allclose(rows, -2.5 * DQ)  # (the same tick thrice: kept as a step)


def test_a_tick_far_from_the_hand_goes_out_in_the_diagnostics():
    """Beyond the near-hand bound's reach there is no bound: the buffer says -1, not inf,
    so that the diagnostics (which refuse non-finite values) can carry it."""
    from services.controller.core import Target

    base, _ = _params()
    assert base.near_hand.enabled and base.near_hand.far < 1.5
    controller = VmcController(base)
    tcp = controller.kin.tcp_pose(READY_Q)
    target = Target(tcp, np.zeros(6), tcp[:3, 3] + [1.5, 0.0, 0.0], np.eye(3))
    out = controller.step(READY_Q, DQ, 0.08, controller.prepare(target, READY_Q), True, 0.1,
                          0.0, False)
    assert out.speed_bound == -1.0
    d = table.diagnostics(out.layout, out.values, stamp=1.0, seq=10, tau=np.zeros(7),
                          alpha=0.1, compute_us=5.0, tracking=True, clipped=False)
    assert m.ControllerDiagnostics.decode(d.encode()).values.size == out.layout.size
