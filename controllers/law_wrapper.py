"""A policy built around the paper's law: what it sees, and what is done with its command.

The law (:class:`~inspect_env.controllers.policy.AdmittancePolicy`, the sphere of
``controllers/admittance.py``) keeps its own state, the sphere's motion. A policy that extends
it without touching it is two maps around one law step, per control step ``k``::

    o'_k = f(o_k)                 what the law sees (e.g. the error of a fused or calibrated
                                  normal instead of the frame's own)
    a_k  = g(o_k, o'_k, pi(o'_k)) what the arm gets: the law's action ``pi(o'_k)`` (its twist in
                                  ``inner.last_output``) with a term added (a curvature
                                  feed-forward, a motion along the optical axis)

The law's state evolves on ``o'`` only, so where ``f`` and ``g`` are the identity the policy is
``AdmittancePolicy`` exactly, perception dropout included (the law never acts on a stale
error); and the policy's own state (a fusion, a calibration phase) is reset with the law's at
every episode. Subclasses implement :meth:`law_observation` (``f``) and :meth:`command`
(``g``), and :meth:`reset_state` for their own state; frames and units as the law's
(camera-frame twists [m/s, rad/s], actions in [-1, 1], ``controllers/policy.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from inspect_env.controllers.admittance import AdmittanceConfig, ControllerOutput
from inspect_env.controllers.policy import AdmittancePolicy, Observation, env_ctrl_dt_s


class AdmittanceWrapper:
    """The law ``inner`` between ``f`` (:meth:`law_observation`) and ``g`` (:meth:`command`);
    a ``Policy`` (module docstring). A subclass's ``__init__`` sets its own attributes after
    ``super().__init__`` and ends with ``self.reset()``."""

    def __init__(self, config: AdmittanceConfig | None = None, ctrl_dt_s: float = 1.0 / 30.0):
        self.inner = AdmittancePolicy(config, ctrl_dt_s)
        self.ctrl_dt_s = float(ctrl_dt_s)

    @classmethod
    def for_env(cls, env: Any, config: AdmittanceConfig | None = None, **options: Any):
        """The policy at ``env``'s control period (as ``AdmittancePolicy.for_env``)."""
        return cls(config, env_ctrl_dt_s(env, options), **options)

    @property
    def config(self) -> AdmittanceConfig:
        return self.inner.config

    @property
    def last_output(self) -> ControllerOutput | None:
        """The law's own output of the last step (its torque and twist, for the harness)."""
        return self.inner.last_output

    def reset(self) -> None:
        """Start an episode: the law at rest, then the subclass's own state."""
        self.inner.reset()
        self.reset_state()

    def act(self, observation: Observation) -> NDArray[np.float32]:
        law_obs = self.law_observation(observation)
        return self.command(observation, law_obs, self.inner.act(law_obs))

    # --- what a subclass provides --------------------------------------------------------------
    def reset_state(self) -> None:
        """Clear the subclass's own state (called by :meth:`reset`, after the law's)."""

    def law_observation(self, observation: Observation) -> Observation:
        """``f``: the observation the law steps on (default: the env's own)."""
        return observation

    def command(
        self, observation: Observation, law_observation: Observation, action: NDArray[np.float32]
    ) -> NDArray[np.float32]:
        """``g``: the action sent, from the law's ``action`` (default: that action)."""
        return action
