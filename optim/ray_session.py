"""Start or join a Ray cluster for :class:`optim.ray_evaluator.RayEvaluator`, failing fast.

* :func:`init_ray` with no address starts a local Ray instance on this machine: no
  dashboard, no usage reporting, every Ray process bound to the loopback interface;
* with an address (``HOST:PORT`` of a head node's GCS, ``ray://HOST:PORT`` or ``auto``) it
  joins that cluster, after checking within seconds that a gRPC server answers there
  (``ray.init`` itself retries a dead address for minutes).

Ray is an optional dependency (the ``ray`` extra); a missing package raises
:class:`RayUnavailableError` naming it.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Iterator
from typing import Any

#: How to install the optional dependency.
RAY_HINT = 'pip install -e ".[ray]"  (or: pip install "ray>=2.9")'

# The HTTP/2 client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS) answers
# with a SETTINGS frame of its own.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
_H2_SETTINGS = 4


class RayUnavailableError(ImportError):
    """The ``ray`` package is not installed."""


class RayConnectionError(ConnectionError):
    """No Ray cluster answers at the given address."""


def import_ray() -> Any:
    """``import ray``, or :class:`RayUnavailableError` with the install command."""
    try:
        import ray
    except ImportError as exc:
        raise RayUnavailableError(
            f"running on Ray needs the optional 'ray' package, which is not installed: {RAY_HINT}"
        ) from exc
    return ray


def _host_port(address: str) -> tuple[str, int]:
    rest = address.split("://", 1)[-1]
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayConnectionError(
            f"bad Ray address {address!r}: expected HOST:PORT (the head node's GCS, as"
            " printed by `ray start --head`), ray://HOST:PORT or auto"
        )
    return host.strip("[]"), int(port)


def check_address(address: str, timeout: float = 3.0) -> None:
    """Check within about ``timeout`` seconds that a gRPC server listens at ``address``.

    Args:
        address: ``HOST:PORT`` or ``ray://HOST:PORT``.
        timeout: Seconds for the TCP connect, and again for the server's first answer.

    Raises:
        RayConnectionError: Naming the address and what went wrong (malformed, unknown host,
            refused, timed out, not a gRPC server).
    """
    host, port = _host_port(address)
    what = f"no Ray cluster at {address}"
    hint = "start one with `ray start --head`, or leave --ray-address out for a local one"
    try:
        conn = socket.create_connection((host, port), timeout=timeout)
    except socket.gaierror as exc:
        raise RayConnectionError(f"{what}: unknown host {host!r} ({exc}); {hint}") from exc
    except TimeoutError as exc:
        raise RayConnectionError(
            f"{what}: connecting timed out after {timeout:g} s; {hint}"
        ) from exc
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise RayConnectionError(f"{what}: {reason}; {hint}") from exc
    header, reason = b"", ""
    with conn:
        try:
            conn.settimeout(timeout)
            conn.sendall(_H2_PREFACE)
            while len(header) < 9:
                data = conn.recv(9 - len(header))
                if not data:
                    break
                header += data
        except TimeoutError:
            reason = f" (no answer in {timeout:g} s)"
        except OSError as exc:
            reason = f" ({exc.strerror or exc})"
    if len(header) < 9 or header[3] != _H2_SETTINGS:
        raise RayConnectionError(
            f"{what}: port {port} is open but does not answer like a Ray GCS (gRPC){reason}; {hint}"
        )


def _resolve(address: str) -> str:
    """``auto`` → the ``HOST:PORT`` of the cluster started on this machine, if Ray knows one."""
    if address != "auto":
        return address
    import_ray()
    try:
        from ray._private.services import canonicalize_bootstrap_address

        found = canonicalize_bootstrap_address("auto")
    except Exception as exc:  # no cluster recorded on this machine
        raise RayConnectionError(f"no Ray cluster found for address 'auto' ({exc})") from exc
    if not found:
        raise RayConnectionError("no Ray cluster found for address 'auto' (none running here?)")
    return found


def init_ray(
    address: str | None = None,
    *,
    num_cpus: int | None = None,
    probe_timeout: float = 3.0,
) -> None:
    """Start a local Ray instance (``address=None``) or join a running cluster.

    Args:
        address: ``None`` for a new local instance; else the cluster to join.
        num_cpus: CPUs the local instance offers (default: this machine's). Ignored with an
            address: a cluster offers what its nodes have.
        probe_timeout: Seconds allowed for each step of :func:`check_address`.

    Raises:
        RayUnavailableError: Ray is not installed.
        RayConnectionError: Nothing (or no Ray cluster) answers at ``address``.
    """
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is not None:
        target = _resolve(address)
        check_address(target, probe_timeout)
        ray = import_ray()
        ray.init(address=target, configure_logging=False, log_to_driver=False)
        return
    ray = import_ray()
    # Ray turns 127.0.0.1 into the machine's outward address unless it believes it runs on a
    # single-node platform; ask it to believe so while it starts, and every Ray process of this
    # instance binds to the loopback interface only.
    from ray._private import ray_constants

    cluster = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        ray.init(
            address="local",
            num_cpus=num_cpus if num_cpus is not None else os.cpu_count(),
            include_dashboard=False,
            _node_ip_address="127.0.0.1",
            configure_logging=False,
            log_to_driver=False,
        )
    finally:
        if cluster is not None:
            ray_constants.ENABLE_RAY_CLUSTER = cluster


@contextlib.contextmanager
def ray_session(address: str | None = None, *, num_cpus: int | None = None) -> Iterator[Any]:
    """:func:`init_ray` for the ``with`` block and ``ray.shutdown()`` after it.

    A Ray already initialised in this process (a notebook, a test) is used as it is and left
    running; with an ``address`` it must be that cluster.

    Yields:
        The ``ray`` module.
    """
    ray = import_ray()
    if ray.is_initialized():
        if address not in (None, "auto"):
            check_address(address)
            current = ray.get_runtime_context().gcs_address
            if _host_port(address) != _host_port(current):
                raise RayConnectionError(
                    f"this process is already connected to the Ray cluster at {current}, not"
                    f" {address}"
                )
        yield ray
        return
    init_ray(address, num_cpus=num_cpus)
    try:
        yield ray
    finally:
        ray.shutdown()


def cluster_cpus() -> int:
    """Whole CPUs of the connected cluster (0 when it has none)."""
    ray = import_ray()
    return int(ray.cluster_resources().get("CPU", 0))


def cluster_gpus() -> int:
    """Whole GPUs of the connected cluster."""
    ray = import_ray()
    return int(ray.cluster_resources().get("GPU", 0))
