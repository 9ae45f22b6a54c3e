"""The daemon's parts: the session, its control socket, systemd notification, the state file."""
