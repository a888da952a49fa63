"""The LED check while armed: once per shot, kept in the summary, fire refused per station."""

from __future__ import annotations

import pytest

from fieldrig.drivers.sim import sim_camera, sim_session
from fieldrig.live.acquisition import SharedTimebase
from fieldrig.live.adapters import AdapterEnvironment, build_adapters
from fieldrig.live.rig import LiveRig, RigSettings, SyncReport
from fieldrig.live.shot import ShotState, ShotWindow, TransitionRefused

from ._live_doubles import FakeController, MemoryWriter, UniformRig
from .test_live_rig import wait_for


class Scripted:
    """A sync check that passes at arming and gives ``armed`` while armed."""

    def __init__(self, armed_ok: bool) -> None:
        self.armed_ok = armed_ok
        self.calls: list[str] = []

    def __call__(self, rig: LiveRig) -> SyncReport:
        state = rig.machine.state.value
        self.calls.append(state)
        ok = state != "armed" or self.armed_ok
        return SyncReport(ok=ok, method="led", at="now", cameras={},
                          detail="" if ok else "right: offset +12.00 +- 0.20 us")


def _rig(station, tmp_path, check, on_fail: str):
    station = station.model_copy(update={"led": station.led.model_copy(update={"on_check_fail": on_fail})})
    env = AdapterEnvironment(station, speed=10.0)
    session = sim_session(env, rig=UniformRig(station))
    adapters = build_adapters(station, env, {"sim": sim_camera})
    live = LiveRig(station, adapters, FakeController(session.clock.now_us), MemoryWriter,
                   RigSettings(shots_dir=tmp_path, flush_interval_s=0.05, min_free_bytes=0,
                               assumed_rate_ev_s=1.0),
                   clock_factory=lambda camera, station: SharedTimebase(), sync_check=check)
    live.start()
    wait_for(lambda: all(w.stats.packets > 3 for w in live.workers.values()), what="packets")
    return live


@pytest.mark.parametrize("on_fail", ["refuse", "warn"])
def test_a_failed_check_while_armed(station, tmp_path, on_fail):
    check = Scripted(armed_ok=False)
    rig = _rig(station, tmp_path, check, on_fail)
    try:
        shot_id = rig.arm(ShotWindow(pre_trigger_ms=5, post_trigger_ms=20), "alice")
        if on_fail == "refuse":
            with pytest.raises(TransitionRefused, match="LED sync check while armed failed"):
                rig.fire("alice")
            assert rig.machine.state == ShotState.ARMED  # still armed: the operator decides
            assert rig.disarm("alice")
            assert check.calls.count("armed") == 1
            return
        rig.fire("alice")
        wait_for(lambda: rig.machine.state == ShotState.IDLE and rig.shots_finalized == 1,
                 what="shot end")
        assert check.calls.count("armed") == 1  # once per shot, however long it is armed
        summary = rig.shot_summary(shot_id)
        assert summary["sync_check"]["ok"] is False
        assert "offset +12.00" in summary["sync_check"]["detail"]
    finally:
        rig.stop()


def test_a_passed_check_while_armed_lets_the_fire_go(station, tmp_path):
    check = Scripted(armed_ok=True)
    rig = _rig(station, tmp_path, check, "refuse")
    try:
        shot_id = rig.arm(ShotWindow(pre_trigger_ms=5, post_trigger_ms=20), "alice")
        rig.fire("alice")
        wait_for(lambda: rig.shots_finalized == 1, what="shot end")
        assert rig.shot_summary(shot_id)["sync_check"]["ok"] is True
    finally:
        rig.stop()
