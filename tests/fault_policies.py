"""Policies that kill their own worker process, for the fault tests of the parallel eval.

``inspect-env eval --policy fault_policies:CrashOnce`` (with this folder on ``sys.path``): the
admittance controller, except that the first process to reach its 10th step in an episode
claims ``$INSPECT_ENV_TEST_MARKER`` (created exclusively, so exactly one crash in the whole run)
and kills itself with SIGKILL. ``CrashAlways``: every episode kills its process.
``RaiseAbove30Deg``: an episode that raises (a failing episode of the serial backend too).
"""

from __future__ import annotations

import os
import signal

import numpy as np

from inspect_env.controllers.policy import AdmittancePolicy


class CrashOnce(AdmittancePolicy):
    def reset(self) -> None:
        super().reset()
        self._steps = 0

    def act(self, observation):  # type: ignore[override]
        self._steps += 1
        if self._steps == 10 and self._claim():
            os.kill(os.getpid(), signal.SIGKILL)
        return super().act(observation)

    @staticmethod
    def _claim() -> bool:
        try:
            os.close(os.open(os.environ["INSPECT_ENV_TEST_MARKER"], os.O_CREAT | os.O_EXCL))
        except FileExistsError:
            return False
        return True


class CrashAlways(CrashOnce):
    @staticmethod
    def _claim() -> bool:
        return True


class RaiseAbove30Deg(AdmittancePolicy):
    """Raises ``RuntimeError`` on the first valid observation whose error exceeds 30 deg: every
    paper-40 episode fails in the same way on every backend, every paper-15 episode runs."""

    def act(self, observation):  # type: ignore[override]
        error = np.asarray(observation["error_cam"], dtype=float)
        if observation["perception_valid"][0] > 0.5 and np.linalg.norm(error) > np.radians(30):
            raise RuntimeError("injected failure: start error above 30 deg")
        return super().act(observation)
