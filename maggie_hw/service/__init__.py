"""The robot service ``maggied``: durable learning, decision log, control socket, systemd."""
