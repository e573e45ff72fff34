"""Camera calibration: boards, detection, intrinsic and stereo solving, camera-model files."""
