"""Signing on the in-memory link: both cores sign and verify, and the flight is the unsigned one, sample for
sample (signing changes the frames' bytes, never what either side decides)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from tools.sweep.memory_link import MemoryLink, MemoryLinkError

KEY_HEX = "c3" * 32
FLIGHT = ["--trajectory", "circle", "--duration", "1", "--quiet"]


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="") as fh:
        return list(csv.reader(fh))


@pytest.mark.slow  # two in-memory flights; the default run flies signed over UDP (integration/test_signing_udp.py)
def test_a_signed_memory_flight_equals_the_unsigned_one(tmp_path: Path) -> None:
    link = MemoryLink(["--signing-key", KEY_HEX], [*FLIGHT, "--signing-key", KEY_HEX, "--csv", str(tmp_path / "s.csv")])
    signed = link.fly()
    plain = MemoryLink([], [*FLIGHT, "--csv", str(tmp_path / "u.csv")]).fly()
    assert signed.outcome.exit_code == 0 == plain.outcome.exit_code, signed.outcome.message
    assert signed.report["link"]["signing_refused"] == 0
    assert link.vcore.server.links["offboard"].stats.signing_refused == 0
    assert link.vcore.server.signing.counts()["offboard"]["good_signatures"] > 1000
    assert _rows(tmp_path / "s.csv") == _rows(tmp_path / "u.csv")


def test_a_bad_key_is_refused_with_the_clis_message() -> None:
    with pytest.raises(MemoryLinkError, match="64 hex digits"):
        MemoryLink(["--signing-key", "abc"], ["--quiet"])
