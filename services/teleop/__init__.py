"""Teleoperation: the scripted expert operator (or a person at a keyboard) driving one robot over the bus."""
