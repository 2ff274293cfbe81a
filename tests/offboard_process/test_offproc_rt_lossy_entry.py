"""The hand-over to OFFBOARD through a lossy link, with the real vehicle core in memory (tools.netem_memory).

Through 20 % loss and 20 +- 10 ms each way (issue 17's link), 9 of 40 seeded full-S2 flights went into a roll
and pitch limit cycle right after the vehicle entered OFFBOARD (body rates to 14 rad/s for 5 s; 13 mm and
50 mm RMSE, seven crashes). In every one the COMMAND_ACK of DO_SET_MODE OFFBOARD had been lost: for the 0.5 s
or more until a retry's ACK the vehicle flew our actuator setpoints while the offboard's estimator was told "input
unknown" and followed the delayed gyro alone. Shaper seed 3 is one of them; the estimator now models our
setpoints as applied from the tick that sends the mode command (SessionSettings.input_from_mode_command), and
the session takes the vehicle's heartbeat in OFFBOARD as the switch when the ACK is lost.
Deterministic (seeded shapers, virtual wall clock); the full flights are slow
(tests/integration/test_lossy_link.py over UDP, and ``python -m tools.netem_memory --seeds 0-39``).
"""

from __future__ import annotations

from tools.netem import Impairment
from tools.netem_memory import LOSSY, fly, rmse_3d

FLIGHT = ["--trajectory", "S2", "--duration", "1", "--quiet"]
SEED = 3  # a shaper seed whose first DO_SET_MODE ACK is lost (the retry's ACK comes 0.52 s later)


def _max_body_rate_after_entry(flight_s: float = 2.0):
    """An on_step hook recording the largest |p, q| (rad/s) in the first ``flight_s`` of OFFBOARD, and it."""
    seen = {"t0": None, "max": 0.0}

    def on_step(v) -> None:
        if v.mode.name != "OFFBOARD":
            return
        if seen["t0"] is None:
            seen["t0"] = v.t_s
        if v.t_s - seen["t0"] <= flight_s:
            p, q = v.plant.x[10], v.plant.x[11]
            seen["max"] = max(seen["max"], (p * p + q * q) ** 0.5)

    return on_step, seen


def test_a_lost_offboard_ack_does_not_start_a_limit_cycle():
    on_step, seen = _max_body_rate_after_entry()
    lossy = fly(LOSSY, FLIGHT, seed=SEED, on_step=on_step)
    on_step_clean, seen_clean = _max_body_rate_after_entry()
    clean = fly(Impairment(), FLIGHT, on_step=on_step_clean)
    acks = [e for e in lossy.offboard.session.phase_log if e[1] == "fly"]
    assert lossy.report["result"]["exit_code"] == 0, lossy.report["result"]["message"]
    # the first ACK was lost: FLY began at the next heartbeat in OFFBOARD (0.18 s), not at the ACK (~0.04 s)
    assert acks and acks[0][0] - seen["t0"] > 0.1
    assert seen["max"] <= 3 * seen_clean["max"], (seen, seen_clean)  # the limit cycle reached 10.9 rad/s here
    assert rmse_3d(lossy.report) <= 3 * rmse_3d(clean.report), (clean.report["tracking_rmse"],
                                                                  lossy.report["tracking_rmse"])  # fmt: skip
