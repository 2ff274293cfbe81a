"""Offboard companion computer: EKF + NLQT/LQT over MAVLink."""
