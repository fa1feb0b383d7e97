"""The real UR5e: ur_rtde arm backend, RealSense camera backend, safety supervisor, twin."""
