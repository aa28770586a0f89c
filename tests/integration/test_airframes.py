"""Every airframe preset flies every law: the daemon's controller (attctl.control.controller.AttitudeController,
the allocation of the airframe's rotors) closed around the SITL's vehicle (sitl.vehicle.Vehicle: the same
airframe's rotors, lag and plant), step for step as `attctl run` + `attctl sitl` fly in lockstep, without the
sockets (the processes are flown by tests/integration/test_demo_airframes.py).

Per preset and law: HOLD brings a 0.3 rad roll/pitch tilt back to level; TRAJECTORY tracks the paper's
references; the hexa holds attitude with one rotor stopped when the allocation is told (ATC_ROT_FAIL).
"""

from __future__ import annotations

import math

import pytest

from attctl.config.schema import load_config
from attctl.config.sections import AttctlConfig
from attctl.control.controller import AttitudeController
from attctl.core.laws import AttitudeState
from attctl.core.registry import LAW_NAMES
from attctl.params.table import LiveSettings
from sitl.config import SitlConfig
from sitl.vehicle import Vehicle

PRESETS = ("paper_plus", "quad_x", "quad_plus", "hexa_x", "hummingbird")
DT = 1e-3


def _fly(preset: str, law: str, mode: str, seconds: float, sitl_sets: tuple[str, ...] = (),
         ctl_sets: tuple[str, ...] = ()) -> tuple[list[tuple[float, ...]], Vehicle]:
    """(per tick: t, |z1| per axis, saturated), the vehicle at the end."""
    cfg = load_config(AttctlConfig, None, [f"airframe.preset={preset}", f"controller.law={law}", *ctl_sets])
    scfg = load_config(SitlConfig, None, [f"airframe.preset={preset}", *sitl_sets])
    ctl = AttitudeController(cfg.airframe.model(), LiveSettings.from_config(cfg), cfg.kinematics())
    veh = Vehicle(scfg)
    rows = []
    o = veh.observe()
    ctl.reset((o[0], o[1], o[2]), (o[3], o[4], o[5]))
    for k in range(int(round(seconds / DT))):
        o = veh.observe()
        t = k * DT
        out = ctl.update(t, DT, AttitudeState((o[0], o[1], o[2]), (o[3], o[4], o[5])), mode, 0.0, None, True)
        assert len(out.controls) == veh.n and all(0.0 <= c <= 1.0 for c in out.controls)
        veh.set_command(out.controls, True)
        veh.step(record=False)
        rows.append((t, *(abs(z) for z in out.z1), out.saturated))
    return rows, veh


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("law", LAW_NAMES)
def test_hold_levels_a_tilted_vehicle(preset: str, law: str) -> None:
    rows, veh = _fly(preset, law, "HOLD", 4.0, ("initial.attitude=[0.3,-0.3,0.2]",))
    tail = [r for r in rows if r[0] >= 3.0]
    worst = max(max(r[1], r[2], r[3]) for r in tail)
    assert worst < 0.02, f"{preset}/{law}: |z1| up to {worst:.3g} rad after 3 s"
    roll, pitch, yaw = veh.observe()[:3]
    assert abs(roll) < 0.02 and abs(pitch) < 0.02 and abs(yaw - 0.2) < 0.02, (roll, pitch, yaw)


#: MC_AIRMODE each law flies the paper's trajectories with: PX4's default (0) except SFTBSC, whose chatter keeps
#: roll/pitch at the rotors' limits so that PX4's airmode-off allocation leaves yaw no room (it drifts by 0.1 to
#: 2.3 rad in 6..10 s on quad_plus, hexa_x, hummingbird); with roll/pitch airmode (1) it tracks on every preset.
AIRMODE = {"cbsc": 0, "sftbsc": 1, "nftbsc": 0, "snftbsc": 0}


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("law", LAW_NAMES)
def test_trajectory_is_tracked(preset: str, law: str) -> None:
    rows, _ = _fly(preset, law, "TRAJECTORY", 8.0, (), (f"controller.airmode={AIRMODE[law]}",))
    tail = [r for r in rows if r[0] >= 6.0]
    worst = max(max(r[1], r[2], r[3]) for r in tail)
    assert math.isfinite(worst) and worst < 0.01, f"{preset}/{law}: |z1| up to {worst:.3g} rad in 6..8 s"


def test_sftbsc_with_airmode_off_loses_the_trajectory_on_the_hummingbird() -> None:
    """The finding behind AIRMODE: PX4's default allocation and SFTBSC's full-range chatter."""
    rows, _ = _fly("hummingbird", "sftbsc", "TRAJECTORY", 8.0, (), ("controller.airmode=0",))
    tail = [r for r in rows if r[0] >= 6.0]
    assert max(max(r[1], r[3]) for r in tail) > 0.1 and sum(r[4] for r in rows) > 0.5 * len(rows)


@pytest.mark.parametrize("rotor", range(1, 7))
def test_hexa_holds_roll_and_pitch_with_a_rotor_stopped(rotor: int) -> None:
    """Told of the failure (ATC_ROT_FAIL / controller.failed_rotors), the allocation re-solves without the rotor:
    roll and pitch are held, yaw is given up (a PNPNPN hexa with one rotor out is not fully controllable: see
    attctl.core.rotor_allocation) and settles to a steady spin against the drag (rigid-body plant, k·ω|ω|)."""
    fault = (f"faults.rotor.index={rotor}", "faults.rotor.efficiency=0", "initial.attitude=[0.2,-0.2,0]",
             "plant.model=rigid_body")
    rows, veh = _fly("hexa_x", "nftbsc", "HOLD", 6.0, fault, (f"controller.failed_rotors=[{rotor}]",))
    tail = [r for r in rows if r[0] >= 4.0]
    worst_rp = max(max(r[1], r[2]) for r in tail)
    assert worst_rp < 0.01, f"rotor {rotor} out: roll/pitch |z1| up to {worst_rp:.3g} rad after 4 s"
    assert veh.speed[rotor - 1] == 0.0
    assert abs(veh.observe()[5]) < 20.0  # yaw rate, rad/s: spinning, not running away


def test_hexa_without_being_told_loses_attitude() -> None:
    fault = ("faults.rotor.index=1", "faults.rotor.efficiency=0", "initial.attitude=[0.2,-0.2,0]",
             "plant.model=rigid_body")
    rows, _ = _fly("hexa_x", "nftbsc", "HOLD", 6.0, fault)
    assert max(max(r[1], r[2]) for r in rows if r[0] >= 4.0) > 0.1
