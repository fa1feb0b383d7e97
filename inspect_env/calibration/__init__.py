"""Fitting the simulation to a real run: the servo's response (``servo``) and the depth error
model (``depth``), checked against the twin (``evaluate``). The calibration file both write and
the env reads is ``inspect_env.envs.calibration_file`` (the env's layer, below this one)."""
