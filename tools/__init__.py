"""User-facing tools around the vehicle and the offboard controller."""
