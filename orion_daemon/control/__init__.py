"""The local control socket: the server on the daemon's loop and the protocol orionctl shares."""
