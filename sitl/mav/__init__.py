"""The vehicle's MAVLink face: sans-IO protocol core (server), telemetry builders, UDP links."""
