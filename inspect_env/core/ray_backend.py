"""Episodes as Ray tasks on an existing cluster (``--ray [ADDRESS]``; optional extra ``ray``).

Ray core, not Ray Tune: an episode is the unit of work, retry and resumption here (a sweep's
settings share their seeds and are summarised by our own code, the same code as the local pool),
and a Ray task is exactly that unit. Tune's unit is a trial (one setting) with its own
checkpoints and experiment folder, which would duplicate the sweep's own bookkeeping and hide
per-episode retries. Each episode is a task with ``max_retries`` (Ray re-runs a task whose
worker or node died, on another one) and ``retry_exceptions`` (an exception is retried too);
what still fails is reported by seed.

Addresses: ``auto`` (a cluster started on this machine with ``ray start``), ``host:port`` (the
head's GCS port, 6379 by default), ``ray://host:10001`` (Ray Client), ``local`` (a private
single-machine Ray instance, started and stopped by this run: for trying it out). ``--ray`` with
no address takes ``RAY_ADDRESS`` from the environment, else ``auto``. A ``host:port`` that does
not answer a TCP connect within ``CONNECT_TIMEOUT_S`` is refused before Ray is asked (Ray's own
connect retries for a minute or more).

Every node needs the same install of inspect-env (the tasks import it by name).

Token authentication (Ray >= 2.61 turns it on for every cluster; 2.52-2.60 with
``RAY_AUTH_MODE=token``): ``ray start`` refuses without a token, and every node and every
client (this module, in ``inspect-env eval --ray``) needs the same one, from ``~/.ray/auth_token``
(``ray get-auth-token --generate`` makes it), ``RAY_AUTH_TOKEN_PATH`` or ``RAY_AUTH_TOKEN``. A
client without it is refused with :data:`TOKEN_HINT`. ``--ray local`` makes its own token.
The cluster commands: ``docs/cluster.md``.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from typing import Any

from inspect_env.core.errors import ConfigError

INSTALL_HINT = "pip install 'inspect-env[ray]'  (or: pip install 'ray>=2.9')"
TOKEN_HINT = (
    "the cluster wants its authentication token, which this machine lacks: copy the head's "
    "~/.ray/auth_token (`ray get-auth-token` there prints it) to ~/.ray/auth_token here, or point "
    "RAY_AUTH_TOKEN_PATH at a copy (docs/cluster.md)"
)
CONNECT_TIMEOUT_S = 3.0


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--ray needs Ray, which is not installed: {INSTALL_HINT}") from None
    return ray


def resolve_address(address: str | None) -> str:
    """``--ray``'s value made concrete: None -> ``RAY_ADDRESS`` or ``auto``."""
    if address in (None, ""):
        return os.environ.get("RAY_ADDRESS") or "auto"
    return address


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of a ``host:port`` or ``ray://host:port`` address, None for the
    discovery names (``auto``, ``local``)."""
    if address in ("auto", "local"):
        return None
    rest = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ConfigError(f"--ray {address!r}: expected auto, local, HOST:PORT or ray://HOST:PORT")
    return host.strip("[]"), int(port)


def _probe(address: str) -> None:
    hp = _host_port(address)
    if hp is None:
        return
    try:
        with socket.create_connection(hp, timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise ConfigError(
            f"--ray {address}: no Ray head answers at {hp[0]}:{hp[1]} ({exc}); start one with "
            "'ray start --head' there, or check the address and the firewall"
        ) from None


def connect(address: str | None, num_cpus: int | None = None) -> str:
    """Connect this process to Ray (``ConfigError`` if Ray is missing or nothing answers);
    returns the address used. ``num_cpus`` only sizes a ``local`` instance."""
    ray = _import_ray()
    address = resolve_address(address)
    _probe(address)
    if ray.is_initialized():
        return address
    kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": "warning"}
    try:
        if address == "local":
            ray.init(num_cpus=num_cpus, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        if isinstance(exc, getattr(ray.exceptions, "AuthenticationError", ())):
            raise ConfigError(f"--ray {address}: {TOKEN_HINT}") from None
        hint = (
            " (start one with 'ray start --head', or use --ray local)" if address == "auto" else ""
        )
        raise ConfigError(f"--ray {address}: could not connect: {exc}{hint}") from None
    return address


def cluster_cpus() -> int:
    """The CPUs of the cluster this process is connected to (``connect`` first)."""
    return int(_import_ray().cluster_resources().get("CPU", 1))


def disconnect() -> None:
    try:
        import ray
    except ImportError:
        return
    if ray.is_initialized():
        ray.shutdown()


def run_tasks(
    fn: Callable[[Any], Any],
    tasks: list[tuple[Any, Any]],
    on_result: Callable[[Any, Any], None],
    on_failure: Callable[[Any, Any], None],
    *,
    attempts: int = 3,
    more: Callable[[], list[tuple[Any, Any]]] | None = None,
) -> None:
    """``fn(arg)`` for every ``(key, arg)`` as a Ray task (``connect`` first); results and
    failures reported by key as they finish, like :func:`.pool.run_tasks`. ``more``, if given,
    is called after each task has been reported and returns further ``(key, arg)`` to run (an
    empty list when there are none for now): work whose arguments depend on earlier results,
    e.g. the next trial of a hyperparameter search."""
    ray = _import_ray()
    from inspect_env.core.tasks import TaskFailure

    remote = ray.remote(num_cpus=1, max_retries=attempts - 1, retry_exceptions=True)(fn)
    pending = {remote.remote(arg): key for key, arg in tasks}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                key = pending.pop(ref)
                try:
                    value = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - a task failed for good: report it
                    cause = getattr(exc, "cause", None) or exc
                    lines = str(cause).strip().splitlines() or [type(cause).__name__]
                    on_failure(key, TaskFailure(attempts, f"{type(cause).__name__}: {lines[-1]}"))
                else:
                    on_result(key, value)
                if more is not None:
                    pending.update({remote.remote(arg): key for key, arg in more()})
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
