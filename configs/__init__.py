"""The example daemon configs (configs/*.toml), simulation cases (cases/), zenoh
configurations (zenoh/) and the systemd unit, installed as package data (see vsd.shipped)."""
