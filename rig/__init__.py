"""The capture rig: camera sources, metronome link, tracking, take protocol, raw session files."""
