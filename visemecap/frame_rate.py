"""The cameras' nominal frame rate: the one default wherever a frame rate is not given."""

#: frames per second of the rig's high-speed cameras (the paper's recordings are at 300 fps);
#: the default of camera sources, simulators, reconstruction, libraries and exports
NOMINAL_FPS = 300.0
