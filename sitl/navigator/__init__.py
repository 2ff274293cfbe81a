"""The navigator: plans (mission, geofence, rally), the mission sequencer, the fence (all pure)."""
