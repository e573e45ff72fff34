"""Real-time marker tracking: detection, identity over frames, layout labelling, LED."""
