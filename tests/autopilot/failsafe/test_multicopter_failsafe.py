"""MulticopterFailsafe (autopilot.failsafe.multicopter): GCS link loss -> RTL, barometer or battery loss ->
LAND, once per cause, only armed and in the air, LAND not replaced by RTL, recoveries announced."""

from __future__ import annotations

from autopilot.failsafe.multicopter import (
    ACT_LAND,
    ACT_OFF,
    ACT_WARN,
    SEV_CRITICAL,
    SEV_INFO,
    MulticopterFailsafe,
    MulticopterFailsafeParams,
    MulticopterObservation,
)
from autopilot.types import Mode


def _obs(t, gcs_last=0.0, pressure_last=None, battery_v=22.0, in_air=True, armed=True):
    return MulticopterObservation(
        t=t,
        wall=t,
        armed=armed,
        in_air=in_air,
        gcs_last=gcs_last,
        pressure_last=t if pressure_last is None else pressure_last,
        battery_v=battery_v,
    )


def test_gcs_loss_returns_to_launch_once_and_recovery_is_announced():
    fs = MulticopterFailsafe()
    assert fs.update(_obs(5.0)).mode is None
    d = fs.update(_obs(10.5))  # 10.5 s since the last heartbeat (COM_DL_LOSS_T 10 s)
    assert d.mode is Mode.RTL and d.reason == "GCS link lost"
    assert any("GCS link lost, returning to launch" in text for _, text in d.texts)
    again = fs.update(_obs(11.0))
    assert again.mode is None and again.active == ["gcs"] and not again.texts  # acts once
    back = fs.update(_obs(11.5, gcs_last=11.4))
    assert back.mode is None and (SEV_INFO, "Failsafe cleared: gcs back") in back.texts


def test_barometer_loss_lands_and_an_rtl_does_not_replace_it():
    fs = MulticopterFailsafe()
    fs.update(_obs(1.0, gcs_last=1.0))
    d = fs.update(_obs(1.6, gcs_last=1.6, pressure_last=1.0))  # 0.6 s > 0.5 s
    assert d.mode is Mode.LAND and (SEV_CRITICAL, "Failsafe: barometer lost, landing") in d.texts
    later = fs.update(_obs(12.0, gcs_last=1.6, pressure_last=1.0))  # and now the GCS is gone too
    assert later.mode is None and any("already landing" in text for _, text in later.texts)


def test_battery_critical_after_the_confirm_time_and_battery_lost():
    fs = MulticopterFailsafe()
    assert fs.update(_obs(1.0, gcs_last=1.0, battery_v=19.0)).mode is None  # a sag: not yet
    assert fs.update(_obs(1.5, gcs_last=1.5, battery_v=21.0)).mode is None  # recovered: timer reset
    assert fs.update(_obs(2.0, gcs_last=2.0, battery_v=19.0)).mode is None
    d = fs.update(_obs(3.1, gcs_last=3.1, battery_v=19.0))
    assert d.mode is Mode.LAND and "battery critical (19.0 V < 19.8 V)" in d.reason
    fs2 = MulticopterFailsafe()
    fs2.update(_obs(1.0, gcs_last=1.0))
    assert fs2.update(_obs(2.5, gcs_last=2.5, battery_v=None)).mode is None
    d2 = fs2.update(_obs(3.5, gcs_last=3.5, battery_v=None))  # 2.5 s without a voltage
    assert d2.mode is Mode.LAND and d2.reason == "battery voltage lost"


def test_nothing_on_the_ground_or_disarmed_and_actions_follow_the_params():
    fs = MulticopterFailsafe()
    assert fs.update(_obs(20.0, in_air=False)).mode is None  # landed: no link-loss RTL
    assert fs.update(_obs(21.0, armed=False)).mode is None
    assert fs.update(_obs(22.0)).mode is Mode.RTL  # airborne with the link still lost: acts now
    p = MulticopterFailsafeParams(nav_dll_act=ACT_WARN, fs_baro_act=ACT_OFF, com_low_bat_act=ACT_LAND)
    fs = MulticopterFailsafe(p)
    d = fs.update(_obs(20.0, pressure_last=1.0))
    assert d.mode is None and any("warning only" in text for _, text in d.texts)
    assert not any("barometer" in text for _, text in d.texts)
