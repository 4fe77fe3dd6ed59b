"""Where the services meet on one machine: a constant of :mod:`cobt.services.config` kept in a
module of its own, so that ``cobt --help`` can name it without loading zenoh's configuration, the
access rules and TLS."""

LOCAL_ENDPOINT = "tcp/127.0.0.1:7448"
"""Where the planner listens, and the others connect, on one machine (zenoh's usual 7447 is left
to a local zenohd)."""
