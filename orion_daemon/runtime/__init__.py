"""The running daemon: clock, periodic tasks, the daemon's state and modes, systemd, logs."""
