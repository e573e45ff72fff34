"""Simulators: synthetic speaker, virtual cameras, virtual metronome, board views."""
