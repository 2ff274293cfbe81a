"""PX4's setpoint semantics through the real UDP path (issue 15): one lockstep vehicle flown in OFFBOARD through
every SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT mask and frame PX4 accepts, and SET_ATTITUDE_TARGET's thrust
variants; the vehicle's ground truth (ODOMETRY) and its POSITION_TARGET_LOCAL_NED echo are checked against the
target worked out here from the frame's definition, and what PX4 refuses is refused with a reason while the
vehicle keeps flying its last good setpoint."""

from __future__ import annotations

import math
import struct

import pytest
from lockstep_peer import LockstepPeer
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.generator.mavcrc import x25crc

pytestmark = pytest.mark.integration

HOLD, OFFBOARD = 0x03040000, 0x00060000
HOME = (47.397742, 8.545594, 488.0)  # the vehicle's default home
R_EARTH = 6378137.0
POS_ONLY_ROS, POS_ONLY, VEL_ONLY, POS_VEL, ACC_ONLY, ALL3 = 0x0FF8, 0x0DF8, 0x0DC7, 0x0DC0, 0x0C3F, 0x0C00
POS_YAW = 0x09F8  # position and yaw
POS_YAW_RATE = 0x05F8  # position and yaw rate
LOCAL, LOCAL_OFFSET, BODY, BODY_OFFSET = 1, 7, 8, 9


def _truth(p: LockstepPeer) -> tuple[float, float, float]:
    od = p.latest["ODOMETRY"]
    return od.x, od.y, od.z


def _yaw(p: LockstepPeer) -> float:
    q = p.latest["ODOMETRY"].q
    return math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))


class Flight:
    """Streams one setpoint (a callable sending it) every tick and flies for a while."""

    def __init__(self, peer: LockstepPeer) -> None:
        self.p = peer
        self.send = lambda p: None

    def local(self, frame: int, mask: int, xyz=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0), yaw=0.0, rate=0.0):
        def send(p: LockstepPeer) -> None:
            p.m.mav.set_position_target_local_ned_send(int(p.t_s * 1e3), p.target, 1, frame, mask, *xyz, *vel,
                                                       *acc, yaw, rate)
        return send

    def glob(self, frame: int, north_m: float, east_m: float, alt: float, mask: int = POS_ONLY):
        lat = HOME[0] + math.degrees(north_m / R_EARTH)
        lon = HOME[1] + math.degrees(east_m / (R_EARTH * math.cos(math.radians(HOME[0]))))

        def send(p: LockstepPeer) -> None:
            p.m.mav.set_position_target_global_int_send(int(p.t_s * 1e3), p.target, 1, frame, mask,
                                                        round(lat * 1e7), round(lon * 1e7), alt, 0, 0, 0, 0, 0, 0,
                                                        0, 0)
        return send

    def once(self, send) -> None:
        """Send one setpoint now and fly 0.3 s on it alone (a frame relative to the vehicle resolves once; the
        10 Hz POSITION_TARGET_LOCAL_NED echo then shows it)."""
        send(self.p)
        self.fly(0.3, lambda p: None)

    def fly(self, seconds: float, send=None, each=None) -> None:
        if send is not None:
            self.send = send
        t_end = self.p.t_s + seconds

        def tick(p: LockstepPeer) -> None:
            self.send(p)
            if each is not None and "ODOMETRY" in p.latest:
                each(p)
        self.p.run(lambda p: p.t_s >= t_end, on_tick=tick, wall_timeout=120)

    def echo(self) -> tuple[float, float, float]:
        t = self.p.latest["POSITION_TARGET_LOCAL_NED"]
        return t.x, t.y, t.z


def _attitude_with_thrust_body(p: LockstepPeer, mask: int, q, thrust_body) -> None:
    """SET_ATTITUDE_TARGET with the thrust_body[3] extension (pymavlink's dialect predates it): framed by hand."""
    codec = p.m.mav
    msg = codec.set_attitude_target_encode(int(p.t_s * 1e3), p.target, 1, mask, q, 0, 0, 0, 0.0)
    base = msg.pack(codec)
    payload = bytes(base[10:10 + base[1]]).ljust(39, b"\0") + struct.pack("<3f", *thrust_body)
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, base[4], base[5], base[6], 82, 0)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(bytes([mavlink.mavlink_map[82].crc_extra]))
    p.m.write(hdr + payload + struct.pack("<H", crc.crc))


def test_every_px4_mask_and_frame_flies_as_px4_would(sitl_lockstep_vehicle):
    peer = LockstepPeer(sitl_lockstep_vehicle.api_port)
    f = Flight(peer)
    try:
        peer.connect()
        peer.m.mav.command_long_send(peer.target, 1, 511, 0, 331, 20000, 0, 0, 0, 0, 0)  # ODOMETRY at 50 Hz
        peer.m.mav.param_request_read_send(peer.target, 1, b"MPC_THR_HOVER", -1)
        peer.command(400, 1)
        # ROS/MAVROS's position-only mask (0x0FF8, force bit set with accelerations ignored) enters OFFBOARD.
        f.fly(0.5, f.local(LOCAL, POS_ONLY_ROS, (1.0, 0.0, -2.5)))
        peer.command(176, 1, 6, 0)
        f.fly(8.0)
        assert peer.acks.get(176) == 0 and peer.heartbeat_mode() == OFFBOARD, peer.texts
        assert math.dist(_truth(peer), (1.0, 0.0, -2.5)) < 0.05
        assert f.echo() == pytest.approx((1.0, 0.0, -2.5), abs=1e-4)

        # LOCAL_OFFSET_NED: relative to where the vehicle is when the setpoint arrives.
        here = _truth(peer)
        f.once(f.local(LOCAL_OFFSET, POS_ONLY, (1.0, 1.0, 0.0)))
        want = (here[0] + 1.0, here[1] + 1.0, here[2])
        assert f.echo() == pytest.approx(want, abs=0.02)
        f.fly(8.0, f.local(LOCAL, POS_ONLY, want))
        assert math.dist(_truth(peer), want) < 0.05

        # Face east (yaw +90 deg), then the body frames: body x is east now.
        f.fly(5.0, f.local(LOCAL, POS_YAW, want, yaw=math.pi / 2))
        assert abs(_yaw(peer) - math.pi / 2) < 0.03
        for frame in (BODY_OFFSET, BODY):
            here, psi = _truth(peer), _yaw(peer)
            f.once(f.local(frame, POS_YAW, (1.0, 0.0, 0.0), yaw=math.pi / 2))
            want = (here[0] + math.cos(psi), here[1] + math.sin(psi), here[2])
            assert f.echo() == pytest.approx(want, abs=0.03), frame
            f.fly(8.0, f.local(LOCAL, POS_YAW, want, yaw=math.pi / 2))
            assert math.dist(_truth(peer), want) < 0.05, frame

        # Velocity only, local and body (facing east: body x velocity is east velocity).
        for frame, (vn, ve) in ((LOCAL, (0.5, 0.0)), (BODY, (0.0, 0.5))):
            f.fly(5.0, f.local(frame, VEL_ONLY | (1 << 10), vel=(0.5, 0.0, 0.0)))
            od = peer.latest["ODOMETRY"]
            v_ned = _rotate(od.q, (od.vx, od.vy, od.vz))  # ODOMETRY velocity is body FRD
            assert v_ned[0] == pytest.approx(vn, abs=0.05) and v_ned[1] == pytest.approx(ve, abs=0.05), frame
            assert abs(v_ned[2]) < 0.03

        # Position + velocity, then acceleration only, then all three.
        here = _truth(peer)
        f.fly(6.0, f.local(LOCAL, POS_VEL | (1 << 10), here, vel=(0.0, 0.0, 0.0)))
        assert math.dist(_truth(peer), here) < 0.05
        z0 = _truth(peer)[2]
        f.fly(1.0, f.local(LOCAL, ACC_ONLY | (1 << 10), acc=(0.6, 0.0, 0.0)))
        od = peer.latest["ODOMETRY"]
        assert _rotate(od.q, (od.vx, od.vy, od.vz))[0] == pytest.approx(0.6, abs=0.15)  # ~ a t after 1 s
        assert abs(_truth(peer)[2] - z0) < 0.1
        target = (2.0, 1.0, -3.0)
        f.fly(9.0, f.local(LOCAL, ALL3 | (1 << 10), target))
        assert math.dist(_truth(peer), target) < 0.05

        # Yaw rate with position held.
        psi0 = _yaw(peer)
        f.fly(1.0, f.local(LOCAL, POS_YAW_RATE, target, rate=0.4))
        assert _wrap(_yaw(peer) - psi0) == pytest.approx(0.4, abs=0.1)

        # SET_POSITION_TARGET_GLOBAL_INT: relative altitude (6 and 3), AMSL (5 and 0), terrain (11).
        for frame, alt, want in ((6, 2.0, (1.0, -1.0, -2.0)), (3, 2.5, (0.0, 1.0, -2.5)),
                                 (5, HOME[2] + 3.0, (1.0, 0.0, -3.0)), (0, HOME[2] + 2.0, (0.0, 0.0, -2.0)),
                                 (11, 2.5, (0.5, 0.5, -2.5))):
            f.fly(8.0, f.glob(frame, want[0], want[1], alt))
            assert f.echo() == pytest.approx(want, abs=0.02), frame  # 1e-7 deg is ~1 cm
            assert math.dist(_truth(peer), want) < 0.06, frame

        # Refused as PX4 refuses, with a reason; the vehicle keeps flying the good setpoint sent beside them (the
        # refused ones do not count as offboard signal: alone they would end OFFBOARD after COM_OF_LOSS_T).
        hold = _truth(peer)
        good = f.local(LOCAL, POS_ONLY, hold)
        for bad, why in ((f.local(LOCAL, ACC_ONLY | (1 << 9), acc=(1.0, 0.0, 0.0)), "force setpoints"),
                          (f.local(6, POS_ONLY, (5.0, 5.0, -5.0)), "unsupported frame 6"),
                          (f.local(LOCAL, 0x09FF, yaw=1.0), "uses no position, velocity or acceleration"),
                          (f.glob(1, 5.0, 5.0, 5.0), "invalid coordinate frame 1")):
            peer.texts.clear()
            f.fly(1.2, lambda p, bad=bad: (bad(p), good(p)))
            assert any(why in t for t in peer.texts), (why, peer.texts)
            assert math.dist(_truth(peer), hold) < 0.05 and peer.heartbeat_mode() == OFFBOARD

        # SET_ATTITUDE_TARGET: attitude + the thrust field, then the thrust_body[3] extension (bit 5).
        hover = peer.params["MPC_THR_HOVER"]
        roll = math.radians(5)
        q_roll = [math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0]

        def att_thrust(p: LockstepPeer) -> None:
            p.m.mav.set_attitude_target_send(int(p.t_s * 1e3), p.target, 1, 0x07, q_roll, 0, 0, 0, hover)

        f.fly(0.6, att_thrust)
        q = peer.latest["ODOMETRY"].q
        assert math.atan2(2 * (q[0] * q[1] + q[2] * q[3]), 1 - 2 * (q[1] ** 2 + q[2] ** 2)) == pytest.approx(
            roll, abs=0.01)
        f.fly(4.0, f.local(LOCAL, POS_ONLY, target))
        q_level = [1.0, 0.0, 0.0, 0.0]
        f.fly(1.0, lambda p: _attitude_with_thrust_body(p, 0x07 | 32, q_level, (0.0, 0.0, -(hover + 0.1))))
        od = peer.latest["ODOMETRY"]
        assert _rotate(od.q, (od.vx, od.vy, od.vz))[2] < -0.3  # more than hover thrust from thrust_body: climbing
        f.fly(1.0, lambda p: _attitude_with_thrust_body(p, 0x07 | 32, q_level, (0.0, 0.0, -(hover - 0.1))))
        od = peer.latest["ODOMETRY"]
        assert peer.latest["ATTITUDE_TARGET"].thrust == pytest.approx(hover - 0.1, abs=1e-3)
        f.fly(5.0, f.local(LOCAL, POS_ONLY, target))
        assert math.dist(_truth(peer), target) < 0.1
    finally:
        peer.close()


def _rotate(q, v):
    """Body FRD vector ``v`` to NED by the unit quaternion ``q`` [w, x, y, z]."""
    w, x, y, z = q
    R = ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
         (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
         (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))
    return tuple(sum(R[i][j] * v[j] for j in range(3)) for i in range(3))


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
