"""Simulated PX4-compatible quadrotor (the vehicle side)."""
