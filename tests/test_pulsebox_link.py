"""One protocol suite for every way to reach a pulse box: the simulated box on a pty,
on socket:// and, with FIELDRIG_PULSEBOX_URL=/dev/ttyACM0 (say), the real hardware.

Tests that need to pull the box's fire input or inject faults run on the simulator only.
"""

import asyncio
import os
import time

import pytest

from fieldrig.drivers.pulsebox import AsyncPulseBox, BoxState, PulseBox, PulseBoxError
from fieldrig.sim.pulsebox import SimPulseBox

HARDWARE_URL = os.environ.get("FIELDRIG_PULSEBOX_URL")
TRANSPORTS = ["pty", "socket"] + (["hardware"] if HARDWARE_URL else [])


class Link:
    def __init__(self, box: PulseBox, sim: SimPulseBox | None) -> None:
        self.box, self.sim = box, sim

    def need_sim(self) -> SimPulseBox:
        if self.sim is None:
            pytest.skip("needs the simulated box (fault injection / fire input)")
        return self.sim


def wait_for(condition, timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.01)
    return condition()


@pytest.fixture(params=TRANSPORTS)
def link(request, tmp_path):
    sim = None
    if request.param == "hardware":
        url = HARDWARE_URL
    else:
        sim = SimPulseBox(count_every=50)
        url = sim.serve_pty(tmp_path / "ttyPULSEBOX") if request.param == "pty" else sim.serve_tcp()
    box = PulseBox(url, timeout_s=1.0, backoff_s=(0.05, 0.2)).open()
    try:
        if box.status()["state"] != "idle":
            box.stop()
        yield Link(box, sim)
    finally:
        box.close()
        if sim is not None:
            sim.close()


def test_identify_and_status(link):
    ident = link.box.identify()
    assert ident["model"] == "fieldrig-pulsebox" and ident["proto"] == 1
    status = link.box.status()
    assert status["state"] == "idle" and link.box.state == BoxState.IDLE


def test_configure_arm_count_disarm(link):
    box = link.box
    box.set_mode("master")
    box.set_train(1000, 100)
    box.set_led(1000)
    box.arm()
    assert box.state == BoxState.ARMED
    first = box.status()["pulses"]
    assert wait_for(lambda: box.status()["pulses"] > first + 50)
    assert box.status()["period_us"] == 1000 and box.status()["led_hz"] == 1000
    with pytest.raises(PulseBoxError, match="E_STATE"):
        box.set_train(2000, 100)  # not while the train runs
    box.disarm()
    assert box.state == BoxState.RUNNING
    box.stop()
    assert box.status()["state"] == "idle"


def test_count_notifications_arrive_while_running(link):
    link.box.start()
    assert wait_for(lambda: link.box.pulses > 0)
    note = link.box.notifications.get(timeout=2.0)
    assert note.kind in ("COUNT", "BOOT")
    link.box.stop()


def test_refused_commands_raise_with_the_error_code(link):
    with pytest.raises(PulseBoxError, match="E_ARGUMENT"):
        link.box.set_train(1000, 400)
    with pytest.raises(PulseBoxError, match="E_STATE"):
        link.box.disarm()
    with pytest.raises(PulseBoxError, match="E_UNKNOWN"):
        link.box.command("SELFDESTRUCT")
    assert link.box.state == BoxState.IDLE  # refusals are answers, not faults


def test_fire_seen_while_armed(link):
    sim = link.need_sim()
    assert not sim.fire()  # not armed: the box ignores the fire input
    link.box.arm()
    time.sleep(0.01)
    assert sim.fire()
    assert wait_for(lambda: link.box.state == BoxState.FIRED)
    assert link.box.fire_event.pulse >= 0
    assert link.box.status()["fire_pulse"] == link.box.fire_event.pulse


def test_garbage_on_the_line_is_a_visible_error_until_recovered(link):
    sim = link.need_sim()
    link.box.arm()
    sim.send_garbage(b"\x00\xff\xfe%%%\n")
    assert wait_for(lambda: link.box.state == BoxState.ERROR)
    assert "garbage" in link.box.error
    with pytest.raises(PulseBoxError, match="in error"):
        link.box.arm()
    assert link.box.status()["state"] == "armed"  # the box itself carried on
    link.box.recover()
    assert link.box.state == BoxState.ARMED and link.box.error is None


def test_line_unplugged_mid_shot_reconnects_and_keeps_the_fault(link):
    sim = link.need_sim()
    link.box.arm()
    before = link.box.status()["pulses"]
    sim.drop_line()
    assert wait_for(lambda: link.box.state == BoxState.ERROR)
    assert "serial line lost" in link.box.error
    assert wait_for(lambda: _answers(link.box))  # reconnected by itself
    status = link.box.recover()
    assert status["state"] == "armed" and status["pulses"] > before  # the train never stopped
    assert [f.kind for f in link.box.faults].count("line") == 1


def test_box_fault_notification_blocks_arming_until_cleared(link):
    from fieldrig.pulsebox.protocol import FaultCode

    sim = link.need_sim()
    sim.raise_fault(FaultCode.OUTPUT, "output 2 shorted")
    assert wait_for(lambda: link.box.state == BoxState.ERROR)
    assert "F_OUTPUT" in link.box.error and "output 2" in link.box.error
    link.box.recover()
    link.box.arm()
    assert link.box.state == BoxState.ARMED


def test_timeout_when_the_box_goes_silent(tmp_path):
    sim = SimPulseBox()
    url = sim.serve_tcp()
    box = PulseBox(url, timeout_s=0.2).open()
    try:
        sim.mute()
        with pytest.raises(PulseBoxError, match="no reply to STATUS"):
            box.status()
        assert box.state == BoxState.ERROR
    finally:
        box.close()
        sim.close()


def test_unreachable_port_names_the_url():
    with pytest.raises(PulseBoxError, match="/dev/does-not-exist"):
        PulseBox("/dev/does-not-exist").open()


def test_async_wrapper_keeps_the_event_loop_free():
    async def scenario():
        sim = SimPulseBox(count_every=20)
        box = await AsyncPulseBox(PulseBox(sim.serve_tcp(), timeout_s=0.3)).open()
        try:
            await box.call("arm")
            note = await asyncio.wait_for(box.notifications.get(), 2.0)
            assert box.state == BoxState.ARMED and note.kind in ("BOOT", "COUNT")
            sim.mute()
            ticks = 0

            async def ticker():
                nonlocal ticks
                while True:
                    ticks += 1
                    await asyncio.sleep(0.005)

            task = asyncio.create_task(ticker())
            with pytest.raises(PulseBoxError, match="no reply"):
                await box.call("status")  # waits 0.3 s for nothing, in a worker thread
            task.cancel()
            assert ticks >= 10  # the loop kept running meanwhile
        finally:
            await box.close()
            sim.close()

    asyncio.run(scenario())


def _answers(box: PulseBox) -> bool:
    try:
        box.status()
    except PulseBoxError:
        return False
    return True


def test_simulated_box_fires_the_simulated_rig(station):
    from fieldrig.sim.pulsebox import RigHooks
    from fieldrig.sim.rig import SimRig

    rig = SimRig(station)
    with SimPulseBox(RigHooks(rig)) as sim:
        assert sim.handle_line("ARM").ok
        time.sleep(0.02)
        assert sim.fire()
        status = sim.status_fields()
        assert status["state"] == "fired"
        fired_at = rig.detonation_time_us - rig.config.pulse_epoch_us
        assert fired_at // 1000 == status["fire_pulse"]
