"""Hosts and their slots: the cores a process may use, the runs a host executes at once
(the sum of its workers' threads), and this worker's share of them."""

from __future__ import annotations

import os


def host_cores() -> int:
    """Cores this process may use (a Slurm or taskset allocation, not the whole node)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def host_of(address: str) -> str:
    return address.rsplit(":", 1)[0].split("://")[-1]


def _this_worker_slots(fallback: dict | None) -> tuple[str | None, int]:
    """(host, runs that can execute at once on it): the threads of all workers on this
    worker's host, asked of the scheduler now (workers may have joined since submission)."""
    try:
        from distributed import get_worker
    except ImportError:  # pragma: no cover
        return None, 1
    try:
        w = get_worker()
    except ValueError:  # called outside a worker (tests, serial use)
        return None, 1
    host = host_of(w.address)
    try:
        from distributed import get_client

        slots = slots_by_host(get_client()).get(host)
    except Exception:  # noqa: BLE001 - no scheduler to ask: the counts of submission
        slots = None
    return host, slots or (fallback or {}).get(host) or w.state.nthreads


def slots_by_host(client) -> dict:
    """Runs that can execute at once per host: the sum of its workers' threads."""
    slots: dict = {}
    for addr, w in client.scheduler_info(n_workers=-1)["workers"].items():
        host = host_of(addr)
        slots[host] = slots.get(host, 0) + int(w.get("nthreads", 1))
    return slots
