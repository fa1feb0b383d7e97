"""The named controllers (``--policy NAME`` in eval, the bridge, a residual's ``base``): one
place that maps a name to the class or factory that builds it, imported only when asked for.

Each maker takes ``(controller, ctrl_dt_s)``: an ``AdmittanceConfig`` (None: the default) and
the control period [s], and returns a fresh policy."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from inspect_env.controllers.admittance import AdmittanceConfig
from inspect_env.controllers.policy import AdmittancePolicy
from inspect_env.core.errors import ConfigError

NAMED_CONTROLLERS = (
    "admittance", "admittance-rangecal", "admittance-curvature", "admittance-curvature-track",
)  # fmt: skip


def controller_maker(name: str) -> Callable[[AdmittanceConfig | None, float], Any]:
    """The maker of the named controller (``NAMED_CONTROLLERS``); ``admittance``: the law."""
    if name == "admittance-rangecal":  # experimental: controllers/range_calibration.py
        from inspect_env.controllers.range_calibration import RangeCalibratedPolicy

        return RangeCalibratedPolicy
    if name == "admittance-curvature":  # scanning curved parts: controllers/curvature.py
        from inspect_env.controllers.curvature import CurvatureFeedforwardPolicy

        return CurvatureFeedforwardPolicy
    if name == "admittance-curvature-track":  # + the tracking gain (docs/scanning.md)
        from inspect_env.controllers.curvature import tracking_policy

        return tracking_policy
    if name != "admittance":
        raise ConfigError(f"no controller named {name!r}: one of {NAMED_CONTROLLERS}")
    return AdmittancePolicy
