"""Where Ray work runs: a local Ray started by this process, or the cluster ``RAY_ADDRESS`` names.

- ``RAY_ADDRESS`` unset (or ``local``): a Ray of this machine is started with as many CPUs as
  the work asks for (``--workers`` rollout tasks, or one per env group).
- ``RAY_ADDRESS=host:port`` (the head's GCS address, ``ray start --head`` prints it), ``auto``
  (a Ray already running on this machine) or ``ray://host:10001`` (Ray Client): the existing
  cluster is joined, and its resources are its own (no CPU count is passed, which Ray refuses
  for a cluster it did not start).

Joining a cluster ships the project's own code with the job: ``irpo_data`` and ``irpo_train``
go as the runtime environment's ``py_modules``, so every worker imports the code of this
checkout, whatever (if anything) of the project is installed on the nodes. The third-party
packages (torch, Stable-Baselines3, gymnasium, the simulators) must be on the nodes: an image
made with ``pip install "irpo-data[train,ray]"`` of the same versions.

Workers never write to the store through this process: each opens it from its location string
(a folder every node sees, or another backend's URL) and writes through it.
"""

from __future__ import annotations

import logging
import os
import re
import socket
from pathlib import Path
from typing import Any

import irpo_data
from irpo_data.base.errors import InvalidData, IrpoError

ADDRESS_VARIABLE = "RAY_ADDRESS"
NAMESPACE = "irpo"
"""The Ray namespace of the project's jobs (its env-group actors are named in it)."""
PROBE_TIMEOUT_S = 5.0
"""How long a ``host:port`` address has to accept a connection before it is called unreachable
(Ray itself retries for minutes, printing a warning every few seconds)."""

_HOST_PORT = re.compile(r"(?P<host>[A-Za-z0-9_.\-]+|\[[0-9A-Fa-f:.]+\]):(?P<port>\d{1,5})")
_started_here = False
"""Whether the Ray this process is connected to is a local one it started (and may restart
with more CPUs)."""


class WorkerLost(IrpoError):
    """A Ray worker that held part of a run (an env group's actor, a run's task) died: its
    node went away or its process was killed. The run stops; its last checkpoint stands."""

    exit_code = 13


def ray_address() -> str | None:
    """``RAY_ADDRESS`` as set (stripped), None when unset, empty or ``local``."""
    address = os.environ.get(ADDRESS_VARIABLE, "").strip()
    return None if address in ("", "local") else address


def check_address(address: str) -> tuple[str, int] | None:
    """Refuse, in one line, an address that is none of ``host:port``, ``auto`` and
    ``ray://host:port``; returns ``(host, port)`` of a plain ``host:port`` (None for the others)."""
    usage = (f"{ADDRESS_VARIABLE}={address!r} is not a Ray address: give the head's host:port "
             "(ray start --head prints it), auto, or ray://host:10001; unset it for a local Ray")
    if address == "auto":
        return None
    client = address.startswith("ray://")
    m = _HOST_PORT.fullmatch(address[len("ray://"):] if client else address)
    if m is None or not 0 < int(m.group("port")) < 65536:
        raise InvalidData(usage)
    return None if client else (m.group("host").strip("[]"), int(m.group("port")))


def _probe(host: str, port: int, address: str) -> None:
    """Refuse an address where nothing accepts a connection, before Ray's own minutes of
    retries."""
    try:
        socket.create_connection((host, port), timeout=PROBE_TIMEOUT_S).close()
    except OSError as e:
        raise InvalidData(f"no Ray cluster answers at {ADDRESS_VARIABLE}={address} "
                          f"({e.strerror or e}); start one with `ray start --head`, or unset "
                          f"{ADDRESS_VARIABLE} for a local Ray") from None


def project_runtime_env() -> dict[str, Any]:
    """The runtime environment a joined cluster's workers get: the project's packages of this
    checkout as ``py_modules`` (bytecode caches left out), one torch thread per worker."""
    folders = [str(Path(irpo_data.__file__).parent),
               str(Path(__file__).parents[1])]  # irpo_train, the package of this module's room
    return {"py_modules": folders, "excludes": ["__pycache__", "*.pyc"],
            "env_vars": {"OMP_NUM_THREADS": "1"}}


def import_ray():
    """The ``ray`` module, or one line saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InvalidData("--executor ray needs Ray: pip install 'irpo-data[ray]'") from None
    return ray


def connect(cpus: int = 1):
    """A connected ``ray`` module: the connection this process already has, else the cluster
    ``RAY_ADDRESS`` names (joined with :func:`project_runtime_env`), else a local Ray started
    with ``cpus`` CPUs. A local Ray this process started with fewer CPUs than ``cpus`` is
    restarted with ``cpus`` (between two pieces of work: nothing of it is in use then)."""
    global _started_here
    ray = import_ray()
    if ray.is_initialized():
        if not _started_here or cluster_cpus(ray) >= cpus:
            return ray
        ray.shutdown()
    address = ray_address()
    if address is None:
        # address="local": a Ray of this process's own, never one that another process
        # started on this machine (ray.init would join it, and refuse num_cpus)
        ray.init(address="local", num_cpus=max(1, int(cpus)), include_dashboard=False,
                 log_to_driver=False, namespace=NAMESPACE, logging_level=logging.WARNING)
        _started_here = True
        return ray
    hostport = check_address(address)
    if hostport is not None:
        _probe(*hostport, address)
    try:
        ray.init(address=address, runtime_env=project_runtime_env(), log_to_driver=False,
                 namespace=NAMESPACE, logging_level=logging.WARNING)
    except (ConnectionError, ValueError, RuntimeError, TimeoutError) as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise InvalidData(f"cannot join the Ray cluster at {ADDRESS_VARIABLE}={address} "
                          f"({first})") from None
    _started_here = False
    return ray


def cluster_cpus(ray) -> float:
    """The CPUs of the Ray this process is connected to, all nodes together."""
    return float(ray.cluster_resources().get("CPU", 0))


def check_cpus(ray, needed: int, what: str) -> None:
    """Refuse work that needs ``needed`` CPUs at once (one per actor) on a Ray that has fewer:
    its actors would wait for a CPU forever."""
    have = cluster_cpus(ray)
    if have < needed:
        where = f"the Ray cluster at {ray_address()}" if ray_address() else "this Ray"
        raise InvalidData(f"{what} need {needed} CPUs at once (one each); {where} has "
                          f"{have:g}")


def lost_worker_errors(ray) -> tuple[type[BaseException], ...]:
    """Ray's exceptions for a worker, an actor or a node that died (not an error raised in
    the work itself)."""
    ex = ray.exceptions
    return tuple(getattr(ex, name) for name in ("RayActorError", "WorkerCrashedError",
                                                 "NodeDiedError", "ActorUnavailableError",
                                                 "OwnerDiedError", "ObjectLostError")
                 if hasattr(ex, name))


def get(ray, refs, what: str):
    """``ray.get(refs)``; an error raised in the work is raised here as itself (a project
    error stays one line), a worker that died is :class:`WorkerLost` naming ``what``."""
    try:
        return ray.get(refs)
    except ray.exceptions.RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, IrpoError):
            raise cause from None
        if isinstance(cause, BaseException) and isinstance(cause, lost_worker_errors(ray)):
            raise WorkerLost(f"{what} died ({type(cause).__name__})") from None
        raise
    except lost_worker_errors(ray) as e:
        raise WorkerLost(f"{what} died ({type(e).__name__})") from None
