"""What moves the rig: the clock, the pre-flight of the commanded sequence, the
supervisor, the real-time drive loop, play and the recorder."""
