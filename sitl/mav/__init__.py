"""The vehicle's MAVLink face, sans-IO: one module per microservice (identity, parameters, commands, setpoints,
missions, streams, lockstep, ftp), the one codec, and the server that routes datagrams between them."""
