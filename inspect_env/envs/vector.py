"""``InspectSurfaceVectorEnv``: N scenes stepped by one call, in one process.

A ``gymnasium.vector.VectorEnv`` over N :class:`InspectSurfaceEnv` (the same config each), the
ids' ``vector_entry_point``::

    envs = gymnasium.make_vec("InspectSurfaceLite-v1", num_envs=16,
                              vectorization_mode="vector_entry_point", perception_model="surrogate")

What a step does once for the whole batch instead of once per env: the action check and clip
(one numpy pass over ``(N, 6)``), the physics of all N arms (one C call,
``inspect_env.robot.sim.ArmBatch``, when the servo's C loop is built), the observation batch
(written into preallocated ``(N, ...)`` arrays), the truncation count. Per env, through the
single env's public step parts (``command``, ``finish_step``): the speedL command, perception,
truth, reward and termination, so the results are those of N single envs bit for bit.

Semantics are those of ``gymnasium.vector.SyncVectorEnv`` over ``gymnasium.make(id)`` with the
same seeds (``reset(seed=s)`` seeds env i with ``s + i``): ``max_episode_steps`` truncation as
``TimeLimit``'s, autoreset ``NEXT_STEP`` (default: the step after an episode ends resets that
env, reward 0, its action ignored) or ``DISABLED`` (``reset(options={"reset_mask": m})``
resets the masked envs). Infos batched as ``VectorEnv._add_info`` does (:func:`batch_infos`).

Bad actions: a batch of the wrong shape, or any env's action non-numeric, NaN or Inf, raises
:class:`BatchActionError` naming the envs before any env is stepped or reset; as in the single
env, an env given NaN/Inf is halted.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from inspect_env.core.errors import ActionError
from inspect_env.envs.env import InspectSurfaceEnv
from inspect_env.envs.registration import EPISODE_S
from inspect_env.envs.vector_batch import BatchedFinish, FinishedInfos, supports
from inspect_env.robot.sim import ArmBatch

AUTORESET_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED)


class BatchActionError(ActionError):
    """Some envs of a batch got a bad action; ``failures`` maps env index to the reason."""

    def __init__(self, failures: dict[int, str]) -> None:
        self.failures = dict(failures)
        lines = "; ".join(f"env {i}: {why}" for i, why in sorted(self.failures.items()))
        super().__init__(f"bad action for env(s) {sorted(self.failures)}: {lines}")

    def __reduce__(self):  # pickled by the process-spread env's workers
        return (type(self), (self.failures,))


class BatchedEnv(VectorEnv):
    """What the in-process and the process-spread batched envs share: ``step`` from
    ``step_envs``, the observation batch ``self._obs``, the batch's shape check."""

    num_envs: int
    _obs: dict[str, NDArray]

    def step(self, actions):
        rewards, terminated, truncated, per_env = self.step_envs(actions)
        infos = batch_infos(list(enumerate(per_env)), self.num_envs)
        return self._copy_obs(), rewards, terminated, truncated, infos

    def step_envs(
        self, actions: Any
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], list[dict[str, Any]]]:
        raise NotImplementedError

    def _check_shape(self, actions: Any) -> NDArray:
        arr = np.asarray(actions)
        if arr.shape != (self.num_envs, 6):
            raise ActionError(
                f"actions must have shape ({self.num_envs}, 6) (one camera twist per env), "
                f"got {arr.shape}"
            )
        return arr

    def _reset_args(
        self, seed: int | list[int | None] | None, options: dict[str, Any] | None
    ) -> tuple[list[int | None], dict[str, Any], NDArray[np.bool_]]:
        """A reset's per-env seeds, its options without ``reset_mask``, and the mask."""
        options = dict(options or {})
        mask = _reset_mask(options.pop("reset_mask", None), self.num_envs)
        return _seeds(seed, self.num_envs), options, mask

    @property
    def observations(self) -> dict[str, NDArray]:
        """The current batch of observations (views; copy before keeping)."""
        return self._obs

    def _copy_obs(self) -> dict[str, NDArray]:
        return {key: value.copy() for key, value in self._obs.items()}


class InspectSurfaceVectorEnv(BatchedEnv):
    """N :class:`InspectSurfaceEnv` stepped per call; see the module docstring."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        batched_finish: bool = True,
        **env_kwargs: Any,
    ) -> None:
        mode = check_batch_args(num_envs, autoreset_mode, env_kwargs)
        if not isinstance(batched_finish, bool):
            raise ValueError(f"batched_finish must be a bool, got {batched_finish!r}")
        env_kwargs.pop("render_mode", None)
        episode_s = env_kwargs.pop("episode_s", EPISODE_S)
        self.envs = [InspectSurfaceEnv(**env_kwargs) for _ in range(num_envs)]
        self.num_envs = num_envs
        if max_episode_steps is None:  # the single env's limit (registration.make_timed)
            max_episode_steps = max(1, round(episode_s / self.envs[0].cfg.ctrl_dt_s))
        self.max_episode_steps = max_episode_steps
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        first = self.envs[0]
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._arms = ArmBatch([env.sim for env in self.envs])
        self._obs = {
            key: np.zeros((num_envs, *space.shape), dtype=space.dtype)
            for key, space in self.single_observation_space.spaces.items()
        }
        self._elapsed = np.zeros(num_envs, dtype=np.int64)
        self._autoreset = np.zeros(num_envs, dtype=bool)
        # The rest of the step over all envs at once where the config allows (vector_batch).
        self._finish = BatchedFinish(self.envs) if batched_finish and supports(self.envs) else None

    @property
    def batched_finish(self) -> bool:
        """True if perception, truth, observation, info and reward run over the batch at once
        (:mod:`inspect_env.envs.vector_batch`), else through each env's ``finish_step``."""
        return self._finish is not None

    @property
    def native_physics(self) -> bool:
        """True if all arms step in one C call (else each arm's own ``ArmSim.step``)."""
        return self._arms.native

    # --- reset -------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray], dict[str, Any]]:
        seeds, options, mask = self._reset_args(seed, options)
        self.last_reset_infos: dict[int, dict[str, Any]] = {}
        for i in np.flatnonzero(mask).tolist():
            obs, info = self.envs[i].reset(seed=seeds[i], options=options or None)
            self._put_obs(i, obs)
            self._elapsed[i] = 0
            self._autoreset[i] = False
            self.last_reset_infos[i] = info
        infos = batch_infos(list(self.last_reset_infos.items()), self.num_envs)
        return self._copy_obs(), infos

    # --- step --------------------------------------------------------------------------------
    def step(self, actions):
        rewards, terminated, truncated, infos = self._step(actions)
        if isinstance(infos, FinishedInfos):  # every env stepped in one batch: arrays as they are
            batched = infos.batched()
        else:
            batched = batch_infos(list(enumerate(infos)), self.num_envs)
        return self._copy_obs(), rewards, terminated, truncated, batched

    def step_envs(
        self, actions: Any
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], list[dict[str, Any]]]:
        """One step of every env: ``(rewards, terminated, truncated, infos)`` with one info
        dict per env; the observations are in ``self.observations``. With ``NEXT_STEP``
        autoreset, an env whose episode ended last step is reset instead (its info is the
        reset's)."""
        rewards, terminated, truncated, infos = self._step(actions)
        if isinstance(infos, FinishedInfos):
            infos = infos.per_env()
        return rewards, terminated, truncated, infos

    def _step(
        self, actions: Any
    ) -> tuple[
        NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_],
        list[dict[str, Any]] | FinishedInfos,
    ]:  # fmt: skip
        """:meth:`step_envs`, the infos of a step that finished every env in one batch left
        as :class:`FinishedInfos`."""
        stepping = ~self._autoreset
        a = self._check_actions(actions)
        n_steps = np.zeros(self.num_envs, dtype=np.int32)
        rows = np.flatnonzero(stepping).tolist()
        if self._finish is not None and rows:
            self._finish.command(rows, a)
        else:
            for i in rows:
                self.envs[i].command(a[i])
        for i in rows:
            n_steps[i] = self.envs[i].physics_substeps()
        self._arms.step(n_steps, stepping)
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        finished: FinishedInfos | None = None
        if self._finish is not None and rows:
            flat, rewards[rows], terminated[rows], finished = self._finish.finish(rows, a)
            for key, part in self._finish.slices.items():
                self._obs[key][rows] = flat[:, part]
            if len(rows) < self.num_envs:
                for i, info in zip(rows, finished.per_env(), strict=True):
                    infos[i] = info
        else:
            for i in rows:
                obs, rewards[i], terminated[i], _, infos[i] = self.envs[i].finish_step(a[i])
                self._put_obs(i, obs)
        self._elapsed[rows] += 1
        limit = self.max_episode_steps
        truncated[rows] = limit is not None and self._elapsed[rows] >= limit
        for i in np.flatnonzero(~stepping).tolist():
            obs, infos[i] = self.envs[i].reset()
            self._elapsed[i] = 0
            self._put_obs(i, obs)
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = terminated | truncated
        if finished is not None and len(rows) == self.num_envs:
            return rewards, terminated, truncated, finished
        return rewards, terminated, truncated, infos

    def _check_actions(self, actions: Any) -> NDArray[np.float32]:
        """The clipped float32 ``(N, 6)`` batch, or :class:`BatchActionError` before anything
        runs. Rows of envs about to be reset are ignored (as ``SyncVectorEnv`` does)."""
        arr = self._check_shape(actions)
        failures = self.action_failures(arr)
        if failures:
            raise BatchActionError(failures)
        # Same values as the single env's np.clip(row, -1, 1).astype(float32), row by row.
        return np.clip(arr, -1.0, 1.0).astype(np.float32)

    def action_failures(self, actions: Any) -> dict[int, str]:
        """The envs (about to step, not to be reset) whose row of the ``(N, 6)`` batch is
        refused, with why; each such env's arm is halted, as the single env's check does."""
        arr = np.asarray(actions)
        stepping = ~self._autoreset
        if arr.dtype.kind not in "fiu":
            bad = np.flatnonzero(stepping).tolist()
            return {i: f"action must be numeric, got {arr.dtype}" for i in bad}
        finite = np.isfinite(arr).all(axis=1)
        failures: dict[int, str] = {}
        for i in np.flatnonzero(stepping & ~finite).tolist():
            try:
                self.envs[i].check_action(arr[i])  # halts the arm, as the single env does
            except ActionError as exc:
                failures[i] = str(exc)
        return failures

    # --- observations ------------------------------------------------------------------------
    def _put_obs(self, i: int, obs: dict[str, NDArray]) -> None:
        for key, value in obs.items():
            self._obs[key][i] = value

    # --- per-env attributes and methods (the same calls as the process-spread env's) ---------
    def env_attr(self, name: str, indices: list[int]) -> list[Any]:
        """``getattr(env_i, name)`` for each index."""
        return [getattr(self.envs[i], name) for i in indices]

    def env_call(self, name: str, indices: list[int], *args: Any, **kwargs: Any) -> list[Any]:
        """``env_i.name(*args, **kwargs)`` for each index."""
        return [getattr(self.envs[i], name)(*args, **kwargs) for i in indices]

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


def check_batch_args(
    num_envs: Any, autoreset_mode: AutoresetMode | str, env_kwargs: dict[str, Any]
) -> AutoresetMode:
    """The checks of a batched env's arguments (in-process or spread over processes); returns
    the autoreset mode."""
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    mode = AutoresetMode(autoreset_mode)
    if mode not in AUTORESET_MODES:
        raise ValueError(f"autoreset_mode must be one of {[m.value for m in AUTORESET_MODES]}")
    if env_kwargs.get("render_mode") is not None:
        raise ValueError("the batched env does not render; use gymnasium.make for that")
    return mode


def batch_infos(items: list[tuple[int, dict[str, Any]]], n: int) -> dict[str, Any]:
    """The infos ``(env index, info)`` batched as ``VectorEnv._add_info`` batches them one env
    at a time (each key an ``(n, ...)`` array typed by its first env's value, ``_key`` the mask
    of the envs that have it, dicts recursively), in one pass per key."""
    keys: dict[str, None] = {}
    for _, info in items:
        keys.update(dict.fromkeys(info))
    out: dict[str, Any] = {}
    for key in keys:
        have = [(i, info[key]) for i, info in items if key in info]
        rows = [i for i, _ in have]
        every = len(have) == n  # the usual case: one array from the list, no scatter
        first = have[0][1]
        if isinstance(first, dict):
            out[key] = batch_infos(have, n)
        else:
            values = [value for _, value in have]
            kind = type(first)
            if kind in (int, float, bool) or issubclass(kind, np.number):
                array = np.array(values, dtype=kind) if every else np.zeros(n, dtype=kind)
            elif isinstance(first, np.ndarray):
                stacked = np.stack(values).astype(first.dtype, copy=False)
                array = stacked if every else np.zeros((n, *first.shape), dtype=first.dtype)
            else:
                array = np.full(n, None, dtype=object)
                every = False
            if not every:
                if array.dtype == object:
                    for i, value in have:
                        array[i] = value
                else:
                    array[rows] = values
            out[key] = array
        if len(have) == n:
            out[f"_{key}"] = np.ones(n, dtype=np.bool_)
        else:
            mask = np.zeros(n, dtype=np.bool_)
            mask[rows] = True
            out[f"_{key}"] = mask
    return out


def _seeds(seed: int | list[int | None] | None, n: int) -> list[int | None]:
    if seed is None:
        return [None] * n
    if isinstance(seed, (int, np.integer)):
        return [int(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"a list of seeds must have num_envs={n} entries, got {len(seeds)}")
    return seeds


def _reset_mask(mask: Any, n: int) -> NDArray[np.bool_]:
    if mask is None:
        return np.ones(n, dtype=bool)
    if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_ or mask.shape != (n,):
        raise ValueError(f"options['reset_mask'] must be a bool numpy array of shape ({n},)")
    return mask
