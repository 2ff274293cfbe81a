"""A ground station's fly-view commands (QGroundControl's buttons, MAVSDK's action plugin): one function each,
one table entry each, answered with one COMMAND_ACK (a refusal says why in STATUSTEXT).

=========================================  ====================================================================
DO_REPOSITION 192                          p1 ground speed (-1: cruise), p4 yaw, p5/p6 lat/lon, p7 alt (NaN
                                           keeps that part; all NaN: "pause", hold where braking stops)
NAV_LOITER_UNLIM 17                        hold at p5/p6/p7 (NaN: here)
DO_ORBIT 34                                p1 radius (m, sign: direction), p2 tangential speed (m/s, NaN: 1),
                                           p3 yaw behaviour, p5/p6 centre (NaN: here), p7 alt AMSL in any
                                           frame (NaN: keep), as PX4 reads it
DO_CHANGE_SPEED 178                        p2 m/s (the reposition's and the mission's)
DO_SET_HOME 179                            p1 1: here; else p5/p6/p7
CONDITION_YAW 115                          p1 deg, p3 direction, p4 1: relative
DO_FLIGHTTERMINATION 185                   p1 > 0.5: motors off
PREFLIGHT_REBOOT_SHUTDOWN 246              p1 1: the vehicle restarts (disarmed only); 2, 3: UNSUPPORTED
DO_MOTOR_TEST 209                          p1 motor 1..4, p2 0 (percent), p3 value, p4 timeout s
MANUAL_CONTROL 69 (message)                x/y/r -1000..1000, z 0..1000: POSCTL's sticks
=========================================  ====================================================================

Positions follow COMMAND_INT's frame (lat/lon scaled by 1e7; GLOBAL* AMSL, *_RELATIVE_ALT above home);
COMMAND_LONG's are degrees and AMSL.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sitl.control.attitude import yaw_of
from sitl.mav.codec import Message
from sitl.mav.links import Command, CommandHandler, Handler, Link, Outcome, Peer, Send, refuse
from sitl.mav.setpoints import MAX_POSITION_M
from sitl.navigator.geofence import stopping_point
from sitl.status import DENIED, UNSUPPORTED
from sitl.vehicle import Vehicle

FRAME_GLOBAL, FRAME_GLOBAL_REL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT = 0, 3, 5, 6
#: DO_ORBIT's speed when param2 is NaN (m/s).
ORBIT_DEFAULT_SPEED_M_S = 1.0

Vec3 = tuple[float, float, float]


class FlyViewCommands:
    """The fly view's commands.

    Args:
        vehicle: the vehicle.
        on_reboot: called after a reboot (the MAVLink side resets its per-link state).
    """

    def __init__(self, vehicle: Vehicle, on_reboot: Callable[[], None] | None = None) -> None:
        self.vehicle = vehicle
        self.on_reboot = on_reboot
        self.table: dict[int, CommandHandler] = {
            192: self.reposition, 17: self.loiter_unlim, 34: self.orbit, 178: self.change_speed, 179: self.set_home,
            115: self.condition_yaw, 185: self.terminate, 246: self.reboot, 209: self.motor_test,
        }
        self.handlers: dict[str, Handler] = {"MANUAL_CONTROL": self.on_manual_control}

    def _refuse(self, text: str, result: int = DENIED) -> Outcome:
        return refuse(self.vehicle.say, text, result)

    def _position(self, cmd: Command, lat_i: int = 4, alt_i: int = 6, amsl: bool = False) -> Vec3 | str:
        """The command's lat/lon/alt (params ``lat_i``, +1, ``alt_i``) in the local frame, NaN parts from here; or
        why it cannot be used. ``amsl``: the altitude is AMSL whatever the frame says."""
        v = self.vehicle
        p = cmd.params
        is_int = cmd.frame is not None
        frame = cmd.frame if is_int else FRAME_GLOBAL
        lat = p[lat_i] * 1e-7 if is_int else p[lat_i]
        lon = p[lat_i + 1] * 1e-7 if is_int else p[lat_i + 1]
        st = v.plant.snapshot()
        here_lat, here_lon, here_alt = v.home.to_geodetic(st.pos_ned_m)
        given = math.isfinite(lat) and math.isfinite(lon) and (lat != 0 or lon != 0)
        lat, lon = (lat, lon) if given else (here_lat, here_lon)
        alt = p[alt_i]
        if not math.isfinite(alt):
            alt = here_alt
        elif frame in (FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT) and not amsl:
            alt = v.home.alt_amsl_m - v.home_ned_m[2] + alt
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return "latitude/longitude out of range"
        n, e, d = v.home.to_local(lat, lon, alt)
        if max(abs(n), abs(e)) > MAX_POSITION_M:
            return "target too far"
        return n, e, d

    def reposition(self, cmd: Command) -> Outcome:
        """DO_REPOSITION (see the module table)."""
        v = self.vehicle
        p = cmd.params
        if all(not math.isfinite(x) for x in (p[4], p[5], p[6])):  # pause: hold where braking stops
            if not v.flying:
                return self._refuse("Pause denied: not flying")
            st = v.plant.snapshot()
            target: Vec3 | str = stopping_point(st.pos_ned_m, st.vel_ned_m_s, v.params["MPC_ACC_HOR"],
                                                v.params["MPC_ACC_DOWN_MAX"])
        else:
            target = self._position(cmd)
        if isinstance(target, str):
            return self._refuse(f"Reposition refused: {target}")
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
        out = Outcome.of(v.reposition(target, yaw))
        if out.result == 0 and math.isfinite(p[0]) and p[0] > 0:
            v.change_speed(p[0])
        return out

    def loiter_unlim(self, cmd: Command) -> Outcome:
        """NAV_LOITER_UNLIM as a command: hold at p5/p6/p7 (NaN: here)."""
        target = self._position(cmd)
        if isinstance(target, str):
            return self._refuse(f"Loiter refused: {target}")
        return Outcome.of(self.vehicle.reposition(target, math.nan))

    def orbit(self, cmd: Command) -> Outcome:
        """DO_ORBIT (see the module table)."""
        p = cmd.params
        if not math.isfinite(p[0]) or p[0] == 0:
            return self._refuse("Orbit refused: radius must be a number other than 0")
        centre = self._position(cmd, amsl=True)  # PX4 reads DO_ORBIT's altitude as AMSL (MAVSDK sends it so)
        if isinstance(centre, str):
            return self._refuse(f"Orbit refused: {centre}")
        speed = p[1] if math.isfinite(p[1]) else ORBIT_DEFAULT_SPEED_M_S
        yaw_behaviour = int(p[2]) if math.isfinite(p[2]) and 0 <= p[2] <= 4 else 0
        clockwise = (p[0] > 0) == (speed >= 0)  # a negative radius or speed turns the other way
        signed_speed = abs(speed) if clockwise else -abs(speed)
        return Outcome.of(self.vehicle.orbit((centre[0], centre[1]), abs(p[0]), signed_speed, centre[2],
                                             yaw_behaviour))

    def change_speed(self, cmd: Command) -> Outcome:
        """DO_CHANGE_SPEED: p2 m/s."""
        return Outcome.of(self.vehicle.change_speed(cmd.params[1]))

    def set_home(self, cmd: Command) -> Outcome:
        """DO_SET_HOME: p1 1 here, else p5/p6/p7 (AMSL)."""
        v = self.vehicle
        if cmd.params[0] == 1:
            return Outcome.of(v.set_home(v.plant.snapshot().pos_ned_m))
        pos = self._position(cmd)
        if isinstance(pos, str):
            return self._refuse(f"Set home refused: {pos}")
        return Outcome.of(v.set_home(pos))

    def condition_yaw(self, cmd: Command) -> Outcome:
        """CONDITION_YAW: p1 deg, p3 -1 counter-clockwise / 1 clockwise (relative), p4 1 relative."""
        v = self.vehicle
        p = cmd.params
        if not math.isfinite(p[0]):
            return self._refuse("Yaw command refused: angle must be a number")
        angle = math.radians(p[0])
        if math.isfinite(p[3]) and p[3] == 1:
            direction = -1.0 if math.isfinite(p[2]) and p[2] == -1 else 1.0
            angle = yaw_of(v.plant.snapshot().quat_wxyz) + direction * angle
        return Outcome.of(v.condition_yaw(angle))

    def terminate(self, cmd: Command) -> Outcome:
        """DO_FLIGHTTERMINATION: p1 > 0.5 stops the motors."""
        if math.isfinite(cmd.params[0]) and cmd.params[0] > 0.5:
            return Outcome.of(self.vehicle.terminate("command"))
        return Outcome(0)

    def reboot(self, cmd: Command) -> Outcome:
        """PREFLIGHT_REBOOT_SHUTDOWN: p1 1 restarts the vehicle (disarmed); 0 nothing; others unsupported."""
        p1 = cmd.params[0]
        if p1 == 0 or not math.isfinite(p1):
            return Outcome(0)
        if p1 != 1:
            return self._refuse("Shutdown and bootloader reboot are not supported by this vehicle", UNSUPPORTED)
        out = Outcome.of(self.vehicle.reboot())
        if out.result == 0 and self.on_reboot is not None:
            self.on_reboot()
        return out

    def motor_test(self, cmd: Command) -> Outcome:
        """DO_MOTOR_TEST: p1 motor 1..4, p2 0 (MOTOR_TEST_THROTTLE_PERCENT), p3 percent, p4 timeout s."""
        p = cmd.params
        if not all(math.isfinite(x) for x in p[:4]):
            return self._refuse("Motor test refused: motor, throttle type, value and timeout must be numbers")
        if int(p[1]) != 0:
            return self._refuse("Motor test refused: only throttle type 0 (percent) is supported", UNSUPPORTED)
        return Outcome.of(self.vehicle.motor_test(int(p[0]), p[2] / 100.0, p[3]))

    def on_manual_control(self, link: Link, peer: Peer, msg: Message) -> list[Send]:
        """MANUAL_CONTROL: normalised sticks to the vehicle (acts in POSCTL)."""
        def norm(x: int) -> float:
            return max(-1.0, min(1.0, x / 1000.0))

        self.vehicle.manual_input(norm(msg.x), norm(msg.y), max(0.0, min(1.0, msg.z / 1000.0)), norm(msg.r))
        return []
