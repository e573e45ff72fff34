"""Camera sources behind :func:`rig.frames.open_source`: ``v4l2:``, ``file:``, ``sim:``."""
