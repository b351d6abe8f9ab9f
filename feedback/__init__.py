"""What the frames mean: sensor model, calibrated curve, force-ratio estimation, classes, alerts, cues.

Pure numpy/scipy: no I/O beyond reading the shipped TOML files, no threads, no Qt.
"""
