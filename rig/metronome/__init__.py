"""Metronome: wire protocol v1, the serial link, and the device->host clock map."""
