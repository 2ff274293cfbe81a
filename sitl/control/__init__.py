"""The vehicle's onboard PX4-style controller: cascade, flight tasks, land detector, params (pure)."""
