"""Ray Core for the commands that scale out past one machine: ``hps localize --ray``,
``scripts/hps_batch.py --ray`` and ``hps bench --ray``.

The same code runs on one machine and on a cluster: ``--ray`` alone (``local``) starts a
Ray of this machine's CPUs for the command and shuts it down at its end; ``--ray auto``
(the cluster this machine belongs to, as ``ray start`` recorded it, or ``$RAY_ADDRESS``),
``--ray HOST:PORT`` (a head node's GCS) or ``--ray ray://HOST:PORT`` (Ray Client) joins a
running cluster and leaves it running. A Ray that this process already runs (a caller's,
or the test session's) is used as it is.

Every node reads the inputs from the same paths (a shared folder: NFS, say); the driver
checks that before any work starts (:func:`require_shared_paths`).
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hps_core.errors import InputError

LOCAL = "local"
CONNECT_TIMEOUT_S = 5.0


def _bootstrap_address(address: str) -> str:
    """``auto`` as Ray resolves it: ``$RAY_ADDRESS``, else the address ``ray start`` wrote
    on this machine; an InputError when there is none."""
    if address != "auto":
        return address
    if os.environ.get("RAY_ADDRESS"):
        return os.environ["RAY_ADDRESS"]
    recorded = Path(os.environ.get("RAY_TMPDIR", "/tmp")) / "ray" / "ray_current_cluster"
    if recorded.is_file() and recorded.read_text().strip():
        return recorded.read_text().strip()
    raise InputError("--ray auto", "no Ray cluster runs on this machine (start one with `ray start --head`)")


def _require_reachable(address: str) -> None:
    """An InputError unless something accepts a TCP connection at ``address``'s host and
    port within a few seconds (Ray's own connect retries for minutes)."""
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise InputError(f"--ray {address}", "not a Ray address: give auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as exc:
        raise InputError(
            f"--ray {address}", f"no Ray cluster answers there ({exc.strerror or exc}); is its head node running?"
        ) from None


@contextmanager
def ray_cluster(address: str = LOCAL, log=print) -> Iterator[None]:
    """Ray for the length of the block: this process's own when it runs one, else a local
    one (``local``, shut down after the block), else the running cluster at ``address``."""
    import ray  # ray: heavy, only with --ray  # noqa: PLC0415

    if ray.is_initialized():
        yield
        return
    try:
        if address in ("", LOCAL):
            # address="local": a new Ray even where `ray start` runs one on this machine (which
            # ray.init() would join otherwise)
            ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False, logging_level="ERROR")
        else:
            resolved = _bootstrap_address(address)
            _require_reachable(resolved)
            ray.init(address=resolved, logging_level="ERROR")
    except InputError:
        raise
    except (ConnectionError, ValueError, RuntimeError, ray.exceptions.RayError) as exc:
        ray.shutdown()
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"--ray {address}", f"cannot join the Ray cluster: {first}") from None
    resources = ray.cluster_resources()
    log(f"ray: {len(ray.nodes())} node(s), {resources.get('CPU', 0):g} CPUs ({address or LOCAL})")
    try:
        yield
    finally:
        ray.shutdown()


def require_shared_paths(paths: list[Path]) -> None:
    """An InputError naming the first of ``paths`` that a live node of the cluster does not
    see (by a zero-CPU task pinned to each node, so that it never waits behind work)."""
    import ray  # ray: heavy, only with --ray  # noqa: PLC0415
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy  # noqa: PLC0415

    absolute = [str(Path(p).resolve()) for p in paths]

    @ray.remote(num_cpus=0, max_retries=0)
    def missing(names: list[str]) -> list[str]:
        return [n for n in names if not os.path.exists(n)]

    nodes = [n for n in ray.nodes() if n.get("Alive")]
    found = ray.get(
        [
            missing.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(
                absolute
            )
            for n in nodes
        ]
    )
    for node, gone in zip(nodes, found):
        if gone:
            raise InputError(
                gone[0],
                f"not found on Ray node {node.get('NodeManagerAddress', node['NodeID'])}: every node must see "
                "the inputs at the same path (a shared folder such as NFS)",
            )
