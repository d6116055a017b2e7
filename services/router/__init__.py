"""The mimic Zenoh router: an embedded ``mode: router`` session every other process connects to."""
