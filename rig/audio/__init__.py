"""The microphone: audio sources, their sample clock mapped onto the host clock, and the
metronome clicks found in the sound (an independent check of the beat clock)."""
