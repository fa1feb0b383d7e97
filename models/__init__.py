"""MJCF models and shipped policies (package data, installed as ``inspect_env.models``)."""
