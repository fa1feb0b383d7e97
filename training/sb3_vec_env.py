"""The batched env (:mod:`inspect_env.envs.vector`) as a stable-baselines3 ``VecEnv``.

SB3's contract differs from Gymnasium's vector API in two ways this adapter bridges: an env
whose episode ends is reset in the same step (its last observation goes in
``infos[i]["terminal_observation"]``, ``infos[i]["TimeLimit.truncated"]`` says a time-out), and
infos are a list of dicts. It runs the batched env with autoreset ``DISABLED`` and resets the
ended envs through ``reset_mask``, so it returns what ``DummyVecEnv`` over N
``gymnasium.make(id)`` returns with the same seeds.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from inspect_env.envs.vector_procs import make_vector_env


class InspectSurfaceSB3VecEnv(VecEnv):
    """``VecEnv`` over one batched env of ``num_envs`` scenes (in ``workers`` processes: see
    :mod:`inspect_env.envs.vector_procs`; 1, the default, runs them in this process)."""

    def __init__(self, num_envs: int, workers: int = 1, **env_kwargs: Any) -> None:
        self.venv = make_vector_env(
            num_envs, workers=workers, autoreset_mode=AutoresetMode.DISABLED, **env_kwargs
        )
        super().__init__(
            num_envs, self.venv.single_observation_space, self.venv.single_action_space
        )
        self._actions: np.ndarray | None = None

    def reset(self):
        seeds = list(self._seeds)
        obs, _ = self.venv.reset(seed=seeds)
        self.reset_infos = [self._reset_info(i) for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def _reset_info(self, i: int) -> dict[str, Any]:
        return dict(self.venv.last_reset_infos.get(i, {}))

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        rewards, terminated, truncated, infos = self.venv.step_envs(self._actions)
        dones = terminated | truncated
        obs = {key: value.copy() for key, value in self.venv.observations.items()}
        for i, info in enumerate(infos):
            info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        if dones.any():
            for i in np.flatnonzero(dones).tolist():
                infos[i]["terminal_observation"] = {k: v[i].copy() for k, v in obs.items()}
            self.venv.reset(options={"reset_mask": dones})
            for i in np.flatnonzero(dones).tolist():
                self.reset_infos[i] = self._reset_info(i)
                for key, value in self.venv.observations.items():
                    obs[key][i] = value[i]
        return obs, rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self.venv.env_attr(attr_name, list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self.venv.env_call("__setattr__", list(self._get_indices(indices)), attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs
    ) -> list[Any]:
        rows = list(self._get_indices(indices))
        return self.venv.env_call(method_name, rows, *method_args, **method_kwargs)

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        classes = self.venv.env_attr("__class__", list(self._get_indices(indices)))
        return [issubclass(cls, wrapper_class) for cls in classes]

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs
