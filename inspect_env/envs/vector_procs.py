"""The batched env spread over processes: ``num_envs`` scenes as ``workers`` batches.

``InspectSurfaceProcVectorEnv(num_envs=32, workers=2)`` runs two worker processes (spawned),
each holding one :class:`~inspect_env.envs.vector.InspectSurfaceVectorEnv` of 16 scenes; a
step sends each worker its slice of the actions, the workers step their batches at the same
time (one core each), and the results are joined in env order. Env ``i`` is the same env, with
the same seed (``reset(seed=s)``: ``s + i``), as env ``i`` of one in-process batched env of
``num_envs``, so the results are those of ``InspectSurfaceVectorEnv(num_envs)`` bit for bit
(``tests/test_vector_env.py``); ``workers=1`` is that env in a child process.

Reached through Gymnasium's vector API as ``gymnasium.make_vec(id, num_envs=32,
vectorization_mode="vector_entry_point", workers=2)`` (:func:`make_vector_env`, the ids'
vector entry point) and through stable-baselines3 as
``InspectSurfaceSB3VecEnv(32, workers=2)`` (``training/sb3_vec_env.py``).
"""

from __future__ import annotations

import multiprocessing
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from numpy.typing import NDArray

from inspect_env.envs.vector import (
    BatchActionError,
    BatchedEnv,
    InspectSurfaceVectorEnv,
    batch_infos,
    check_batch_args,
)


def split(num_envs: int, workers: int) -> list[tuple[int, int]]:
    """``[start, stop)`` env ranges of the workers: as even as possible, in env order."""
    if not isinstance(workers, int) or not 1 <= workers <= num_envs:
        raise ValueError(f"workers must be an int in [1, num_envs={num_envs}], got {workers!r}")
    base, extra = divmod(num_envs, workers)
    out, start = [], 0
    for w in range(workers):
        stop = start + base + (1 if w < extra else 0)
        out.append((start, stop))
        start = stop
    return out


def _worker(conn: Connection, num_envs: int, kwargs: dict[str, Any]) -> None:
    """One worker: an in-process batched env, driven by (command, payload) messages."""
    try:
        venv = InspectSurfaceVectorEnv(num_envs, **kwargs)
        conn.send(("ok", None))
    except Exception as exc:  # reported to the parent, which raises it
        conn.send(("error", exc))
        return
    while True:
        cmd, payload = conn.recv()
        try:
            if cmd == "step":
                rewards, terminated, truncated, infos = venv.step_envs(payload)
                out: Any = (rewards, terminated, truncated, infos, venv.observations)
            elif cmd == "reset":
                seeds, options = payload
                venv.reset(seed=seeds, options=options)
                out = (venv.observations, venv.last_reset_infos)
            elif cmd == "check":  # the refused rows; each env's own check halts its arm
                out = venv.action_failures(payload)
            elif cmd == "attr":
                name, rows = payload
                out = [getattr(venv.envs[i], name) for i in rows]
            elif cmd == "call":
                name, rows, args, kw = payload
                out = [getattr(venv.envs[i], name)(*args, **kw) for i in rows]
            elif cmd == "close":
                venv.close()
                conn.send(("ok", None))
                return
            else:
                raise ValueError(f"unknown worker command {cmd!r}")
            conn.send(("ok", out))
        except Exception as exc:
            conn.send(("error", exc))


class InspectSurfaceProcVectorEnv(BatchedEnv):
    """``num_envs`` scenes in ``workers`` processes; see the module docstring."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        workers: int = 2,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **env_kwargs: Any,
    ) -> None:
        mode = check_batch_args(num_envs, autoreset_mode, env_kwargs)
        self.ranges = split(num_envs, workers)
        self.num_envs = num_envs
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        kwargs = {**env_kwargs, "max_episode_steps": max_episode_steps, "autoreset_mode": mode}
        ctx = multiprocessing.get_context("spawn")
        self._conns: list[Connection] = []
        self._procs = []
        for start, stop in self.ranges:
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(child, stop - start, kwargs), daemon=True)
            proc.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(proc)
        self._closed = False
        try:
            self._gather()
        except BaseException:
            self._terminate()
            raise
        # spaces from a local env of the same config (cheap, no episode): the workers' own
        probe = InspectSurfaceVectorEnv(1, **env_kwargs)
        self.single_observation_space = probe.single_observation_space
        self.single_action_space = probe.single_action_space
        self.max_episode_steps = probe.max_episode_steps
        probe.close()
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._obs = {
            key: np.zeros((num_envs, *space.shape), dtype=space.dtype)
            for key, space in self.single_observation_space.spaces.items()
        }
        self.last_reset_infos: dict[int, dict[str, Any]] = {}

    # --- messaging ---------------------------------------------------------------------------
    def _gather(self) -> list[Any]:
        """Every worker's reply, in order; a worker's exception is raised here (after all
        replies are in, so the pipes stay in step)."""
        replies = [conn.recv() for conn in self._conns]
        for status, value in replies:
            if status == "error":
                raise value
        return [value for _, value in replies]

    def _send_all(self, cmd: str, payloads: list[Any]) -> list[Any]:
        for conn, payload in zip(self._conns, payloads, strict=True):
            conn.send((cmd, payload))
        return self._gather()

    def _put(self, start: int, obs: dict[str, NDArray]) -> None:
        for key, value in obs.items():
            self._obs[key][start : start + len(value)] = value

    # --- the VectorEnv API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray], dict[str, Any]]:
        seeds, options, mask = self._reset_args(seed, options)
        payloads = []
        for start, stop in self.ranges:
            opts = {**options, "reset_mask": mask[start:stop].copy()}
            payloads.append((seeds[start:stop], opts))
        replies = self._send_all("reset", payloads)
        self.last_reset_infos = {}
        for (start, _), (obs, infos) in zip(self.ranges, replies, strict=True):
            self._put(start, obs)
            self.last_reset_infos.update({start + i: info for i, info in infos.items()})
        items = sorted(self.last_reset_infos.items())
        return self._copy_obs(), batch_infos(items, self.num_envs)

    def step_envs(
        self, actions: Any
    ) -> tuple[NDArray[np.float64], NDArray[np.bool_], NDArray[np.bool_], list[dict[str, Any]]]:
        """As :meth:`InspectSurfaceVectorEnv.step_envs`, the batches stepped in parallel."""
        arr = self._check_shape(actions)
        self._refuse_bad(arr)
        replies = self._send_all("step", [arr[a:b] for a, b in self.ranges])
        rewards = np.concatenate([r[0] for r in replies])
        terminated = np.concatenate([r[1] for r in replies])
        truncated = np.concatenate([r[2] for r in replies])
        infos = [info for r in replies for info in r[3]]
        for (start, _), r in zip(self.ranges, replies, strict=True):
            self._put(start, r[4])
        return rewards, terminated, truncated, infos

    def _refuse_bad(self, arr: NDArray) -> None:
        """:class:`BatchActionError` before any worker steps, as the in-process env: rows of
        envs about to be reset are ignored there, so only finite-ness of the others counts."""
        if arr.dtype.kind in "fiu" and np.isfinite(arr).all():
            return
        failures: dict[int, str] = {}
        replies = self._send_all("check", [arr[a:b] for a, b in self.ranges])
        for (a, _), found in zip(self.ranges, replies, strict=True):
            failures.update({a + i: why for i, why in found.items()})
        if failures:
            raise BatchActionError(failures)

    # --- per-env attributes and methods (what stable-baselines3's VecEnv asks for) ------------
    def _by_worker(self, indices: list[int]) -> list[list[int]]:
        return [[i - a for i in indices if a <= i < b] for a, b in self.ranges]

    def env_attr(self, name: str, indices: list[int]) -> list[Any]:
        """``getattr(env_i, name)`` for each index (values are pickled back)."""
        rows = self._by_worker(indices)
        replies = self._send_all("attr", [(name, r) for r in rows])
        return _in_order(indices, self.ranges, replies)

    def env_call(self, name: str, indices: list[int], *args: Any, **kwargs: Any) -> list[Any]:
        """``env_i.name(*args, **kwargs)`` for each index."""
        rows = self._by_worker(indices)
        replies = self._send_all("call", [(name, r, args, kwargs) for r in rows])
        return _in_order(indices, self.ranges, replies)

    def close_extras(self, **kwargs: Any) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._send_all("close", [None] * len(self._conns))
        except (OSError, EOFError):
            pass
        self._terminate()

    def _terminate(self) -> None:
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        for conn in self._conns:
            conn.close()


def _in_order(indices: list[int], ranges: list[tuple[int, int]], replies: list[list[Any]]):
    """Worker replies (each in its rows' order) back into the order of ``indices``."""
    queues = [iter(r) for r in replies]
    out = []
    for i in indices:
        w = next(k for k, (a, b) in enumerate(ranges) if a <= i < b)
        out.append(next(queues[w]))
    return out


def make_vector_env(num_envs: int, workers: int = 1, **kwargs: Any) -> VectorEnv:
    """The ids' vector entry point: the in-process batched env, or with ``workers`` > 1 the
    batches spread over that many processes."""
    if workers == 1:
        return InspectSurfaceVectorEnv(num_envs, **kwargs)
    return InspectSurfaceProcVectorEnv(num_envs, workers=workers, **kwargs)
