"""The serial link to the Mega (handshake, reconnects, framing), its health, and the local control socket."""
