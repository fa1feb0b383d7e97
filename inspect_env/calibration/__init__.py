"""Fitting the simulation to a real run: the servo's response (``servo``), the depth error
model (``depth``), and the calibration file both write and the env reads (``file``)."""
