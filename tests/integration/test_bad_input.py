"""Acceptance 4 of the vehicle issue: bad input over real UDP is ignored or refused; the vehicle keeps going."""

from __future__ import annotations

import math
import os
import socket
import struct
import time

import pytest
from mavutil_client import Gcs
from pymavlink.dialects.v20 import common as mavlink

pytestmark = pytest.mark.integration


def test_garbage_truncated_unknown_wrong_target_nan_and_bad_params(vehicle_factory):
    vp = vehicle_factory()
    gcs = Gcs(vp.gcs_port)
    try:
        gcs.heartbeat()
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dest = vp.gcs_bind
        codec = mavlink.MAVLink(None, srcSystem=250, srcComponent=1)
        good = codec.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(codec)
        unknown = bytearray(good)
        unknown[7:10] = (40000).to_bytes(3, "little")
        blasts = [os.urandom(n) for n in (1, 7, 64, 280, 1400)] + [good[:5], good[:-1], bytes(unknown),
                                                                  b"\xfd" * 300, b"\xfe\x09" + os.urandom(20)]
        t0 = time.monotonic()
        for _ in range(20):
            for b in blasts:
                raw.sendto(b, dest)
        raw.close()
        # Wrong target: ignored (no ACK), nothing armed.
        gcs.m.mav.command_long_send(vp.sysid + 50, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        assert gcs.recv("COMMAND_ACK", 1.0) is None
        # NaN where a number is needed: refused with a reason.
        ack = gcs.command(400, math.nan)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        ack = gcs.command(176, math.nan, math.nan, math.nan)
        assert ack is not None and ack.result == mavlink.MAV_RESULT_DENIED
        # Unknown param and wrong type: refused, value unchanged, STATUSTEXT says why.
        gcs.m.mav.param_set_send(gcs.target, 1, b"NOT_A_PARAM", 1.0, 9)
        int_bits = struct.unpack("<f", struct.pack("<i", 5))[0]
        pv = gcs.param_set("MIS_TAKEOFF_ALT", int_bits, ptype=6)
        assert pv is not None and pv.param_value == 2.5
        gcs.recv("NONE", 1.5)  # collect the STATUSTEXTs that follow
        assert any("unknown param" in t for t in gcs.texts) and any("refused" in t for t in gcs.texts), gcs.texts
        # The heartbeat never stopped and the vehicle still answers.
        beats = 0
        deadline = time.monotonic() + 3.2
        while time.monotonic() < deadline:
            if gcs.recv("HEARTBEAT", 1.2) is not None:
                beats += 1
        assert beats >= 3
        assert gcs.command(400, 1).result == 0
        assert time.monotonic() - t0 < 30
    finally:
        gcs.close()
    assert vp.proc.poll() is None, "vehicle died"
    log = vp.log()
    assert "Traceback" not in log and "ERROR" not in log, log[-3000:]
