"""What the ground station (gcs) and the simulator (sim) share beyond the wire contracts.

protocols/ holds the wire contracts (no I/O). fleetbase/ sits beside it at the
bottom of the import graph: the transport layer (rover URLs, UDP/TCP/serial/Zenoh
links), the one helper that validates a TOML table into a frozen dataclass, and
the ``UserError`` base class the command lines turn into one line and exit code 2.
It imports only protocols and the standard library / third-party packages;
gcs and sim import it, never the other way round.
"""
