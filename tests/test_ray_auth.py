"""``--ray`` against a cluster with token authentication (Ray >= 2.52; on for every cluster from
2.61) when this machine has no token: one line saying where the token comes from, not Ray's
traceback. Ray's refusal is stood in for (the two-node test meets the real one)."""

from __future__ import annotations

import pytest

from inspect_env.core import ray_backend
from inspect_env.core.errors import ConfigError


def test_a_client_without_the_token_is_told_where_it_comes_from(monkeypatch):
    ray = pytest.importorskip(
        "ray", reason="Ray is an optional extra: pip install 'inspect-env[ray]'"
    )
    error = getattr(ray.exceptions, "AuthenticationError", None)
    if error is None:
        pytest.skip(f"Ray {ray.__version__} has no token authentication (2.52+)")

    def refuse(**kwargs):
        raise error("Token authentication is enabled on this client, but it has no token")

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", refuse)
    with pytest.raises(ConfigError) as info:
        ray_backend.connect("auto")
    text = str(info.value)
    assert "\n" not in text and "~/.ray/auth_token" in text and "RAY_AUTH_TOKEN_PATH" in text
    assert "ray get-auth-token" in text and "docs/cluster.md" in text
