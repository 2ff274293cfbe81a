"""A small synchronous pymavlink GCS client for tests (mavutil is fine outside the event loop)."""

from __future__ import annotations

import math
import time

from pymavlink import mavutil


class Gcs:
    """mavutil as a ground station on a vehicle's GCS (or offboard) link."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190) -> None:
        self.m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid, source_component=compid,
                                            dialect="common")
        self.texts: list[str] = []

    def close(self) -> None:
        self.m.close()

    def heartbeat(self, timeout: float = 10.0):
        hb = self.m.wait_heartbeat(timeout=timeout)
        assert hb is not None, "no HEARTBEAT from the vehicle"
        return hb

    @property
    def target(self) -> int:
        return self.m.target_system

    def recv(self, types, timeout: float = 2.0, cond=None):
        """Next message of ``types`` (satisfying ``cond``) within ``timeout`` s; STATUSTEXTs are collected."""
        types = [types] if isinstance(types, str) else list(types)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.m.recv_match(blocking=True, timeout=max(0.01, deadline - time.monotonic()))
            if msg is None:
                continue
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            if msg.get_type() in types and (cond is None or cond(msg)):
                return msg
        return None

    def command(self, cmd: int, *params: float, timeout: float = 3.0, attempts: int = 3):
        """COMMAND_LONG and its ACK, resent (same confirmation: the vehicle answers a resend without acting
        twice) as a ground station does when no ACK comes within timeout / attempts."""
        p = list(params) + [math.nan] * (7 - len(params))
        for _ in range(attempts):
            self.m.mav.command_long_send(self.target, 1, cmd, 0, *p)
            ack = self.recv("COMMAND_ACK", timeout / attempts, cond=lambda a: a.command == cmd)
            if ack is not None:
                return ack
        return None

    def param_set(self, name: str, value: float, ptype: int = 9):
        self.m.mav.param_set_send(self.target, 1, name.encode(), value, ptype)
        return self.recv("PARAM_VALUE", 3.0, cond=lambda p: p.param_id == name)

    def param_read(self, name: str):
        self.m.mav.param_request_read_send(self.target, 1, name.encode(), -1)
        return self.recv("PARAM_VALUE", 3.0, cond=lambda p: p.param_id == name)

    def local_position(self, timeout: float = 2.0):
        return self.recv("LOCAL_POSITION_NED", timeout)

    def wait_mode(self, custom_mode: int, timeout: float) -> bool:
        return self.recv("HEARTBEAT", timeout, cond=lambda h: h.custom_mode == custom_mode) is not None
