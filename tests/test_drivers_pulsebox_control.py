"""The shot logic's view of the pulse box: fire notifications to master time, status without I/O."""

from __future__ import annotations

import queue
from types import SimpleNamespace

from fieldrig.drivers.pulsebox import BoxState
from fieldrig.drivers.pulsebox_control import PulseBoxControl
from fieldrig.pulsebox.protocol import Notification


def box(state=BoxState.ARMED):
    return SimpleNamespace(url="loop://", state=state, error=None, faults=[], on_notification=None)


def fired(control: PulseBoxControl, pulse: int, offset: int) -> int:
    got: queue.Queue[int] = queue.Queue()
    control.set_fire_listener(got.put)
    control.box.on_notification(Notification("FIRE", {"pulse": pulse, "offset_us": offset}))
    return got.get(timeout=5)


def test_fire_time_from_the_lookup_then_the_nominal_train():
    control = PulseBoxControl(box(), period_us=1000,
                              fire_time=lambda note: 5_000_000 + int(note.fields["offset_us"]))
    assert fired(control, 12, 345) == 5_000_345
    control.fire_time = lambda note: None  # the master's edges never showed the pulse
    assert fired(control, 12, 345) == 12 * 1000 + 345


def test_status_reads_the_box_state_and_counts_line_faults():
    b = box(BoxState.DISCONNECTED)
    b.faults = [SimpleNamespace(kind="line"), SimpleNamespace(kind="garbage")]
    status = PulseBoxControl(b, 1000).status()
    assert not status.connected and not status.can_fire and status.line_faults == 1
    assert "disconnected" in status.detail
