"""Processes of one distributed run: who this process is, and the few collectives the VPR loop
needs (`torch.distributed`; gloo on the CPU, NCCL on CUDA).

A run is one process (`World()`: rank 0 of 1; nothing here initialises anything, so a
1-process run is exactly what it was before distributed training existed) or ``WORLD_SIZE``
processes started either by `launch_local` (``ugna train --nproc N``: `torch.multiprocessing`
spawn on this machine, a free localhost port) or by ``torchrun`` (``RANK``, ``WORLD_SIZE``,
``LOCAL_RANK``, ``LOCAL_WORLD_SIZE``, ``MASTER_ADDR`` / ``MASTER_PORT`` in the environment;
`World.from_env` reads them). Rank 0 is the only writer of a run's files; the others read.

Collectives exchange picklable Python objects (`all_gather_object`, `broadcast_object_list`):
the VPR loop gathers descriptor blocks of a few hundred x 512 float32, triplet lists and
rendered views, where one pickled exchange per epoch step costs less than shaping every
variable-length result into padded tensors. Everything is in rank order, so a gathered list is
the list one process would have made.

Imports torch only inside the functions that need it.
"""
from __future__ import annotations

import os
import socket
from datetime import timedelta
from dataclasses import dataclass
from typing import Any, Callable, Sequence, TypeVar

from ugna.errors import UgnaError

T = TypeVar("T")
COLLECTIVE_TIMEOUT_MIN = 180
"""How long a rank waits in a collective: long enough for rank 0 alone to fit a renderer or
train the UE network while the others wait (a dead peer is noticed at once, not by this)."""
ENV_KEYS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "LOCAL_WORLD_SIZE")


@dataclass(frozen=True)
class World:
    """This process's place among the run's processes (default: the only one)."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0
    local_size: int = 1
    """Processes of the run on this machine (``LOCAL_WORLD_SIZE``; threads are split by it)."""

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that writes the run's files."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.size > 1

    @classmethod
    def from_env(cls) -> "World":
        """The world torchrun (or `launch_local`) describes in the environment; a lone
        process without those variables is `World()`."""
        if "WORLD_SIZE" not in os.environ:
            return cls()
        try:
            rank, size = int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"])
            local = int(os.environ.get("LOCAL_RANK", rank))
            local_size = int(os.environ.get("LOCAL_WORLD_SIZE", size))
        except (KeyError, ValueError) as e:
            raise UgnaError(f"distributed environment incomplete or malformed ({e}); set RANK, "
                            "WORLD_SIZE and LOCAL_RANK (torchrun does)") from None
        if not (0 <= rank < size and 0 <= local < local_size):
            raise UgnaError(f"RANK={rank} / WORLD_SIZE={size} / LOCAL_RANK={local} are "
                            "inconsistent")
        return cls(rank, size, local, local_size)

    # -- collectives (no-ops for one process) --------------------------------------------------
    def barrier(self) -> None:
        if self.distributed:
            import torch.distributed as dist

            dist.barrier()

    def all_gather(self, obj: T) -> list[T]:
        """Every rank's `obj`, in rank order (`[obj]` for one process)."""
        if not self.distributed:
            return [obj]
        import torch.distributed as dist

        out: list = [None] * self.size
        dist.all_gather_object(out, obj)
        return out

    def broadcast(self, obj: T) -> T:
        """Rank 0's `obj` on every rank."""
        if not self.distributed:
            return obj
        import torch.distributed as dist

        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def all_sum(self, values: Sequence[float]) -> list[float]:
        """Element-wise sum of `values` over the ranks (float64)."""
        if not self.distributed:
            return [float(v) for v in values]
        return [float(sum(col)) for col in zip(*self.all_gather([float(v) for v in values]))]

    def on_main(self, fn: Callable[[], T]) -> T:
        """`fn()` on rank 0 only, its result broadcast to every rank; an error on rank 0 is
        raised on every rank (its type on rank 0, a `UgnaError` naming it elsewhere)."""
        if not self.distributed:
            return fn()
        error, out = None, None
        if self.is_main:
            try:
                out = fn()
            except Exception as e:  # noqa: BLE001 - re-raised below, on every rank
                error = e
        failed, out = self.broadcast((None if error is None else _describe(error), out))
        if error is not None:
            raise error
        if failed is not None:
            raise UgnaError(f"rank 0 failed: {failed}")
        return out

    def rank0_first(self, fn: Callable[[], T]) -> T:
        """`fn()` on rank 0, then (after a barrier) on the others: e.g. rank 0 opens a store
        as its writer before the others open it read-only. An error on rank 0 is raised on
        every rank (no rank is left waiting at the barrier)."""
        if not self.distributed:
            return fn()
        kept: list = []
        self.on_main(lambda: kept.append(fn()))  # only success is broadcast, not the result
        return kept[0] if self.is_main else fn()

    def broadcast_buffers(self, module) -> None:
        """Rank 0's buffers (BatchNorm running statistics) into `module` on every rank: ranks
        that trained on different batches agree again before they embed."""
        if not self.distributed:
            return
        import torch.distributed as dist

        for buf in module.buffers():
            dist.broadcast(buf, src=0)

    # -- sharding ------------------------------------------------------------------------------
    def block(self, n: int, unit: int = 1) -> tuple[int, int]:
        """This rank's contiguous share ``[lo, hi)`` of ``range(n)``, cut at multiples of
        `unit` (e.g. the embedding batch, so batches are the ones one process would make):
        the ``ceil(n / unit)`` units are split as evenly as possible, earlier ranks first."""
        units = -(-n // unit)
        per, extra = divmod(units, self.size)
        lo_u = self.rank * per + min(self.rank, extra)
        hi_u = lo_u + per + (self.rank < extra)
        return min(lo_u * unit, n), min(hi_u * unit, n)

    def map_blocks(self, items: Sequence, fn: Callable[[Sequence], list],
                   unit: int = 1) -> list:
        """``fn(items)`` computed in blocks: each rank applies `fn` to its `block` of `items`
        and the results are gathered in order, so every rank gets the whole list."""
        if not self.distributed:
            return list(fn(items))
        lo, hi = self.block(len(items), unit)
        return [x for part in self.all_gather(list(fn(items[lo:hi]))) for x in part]


def _describe(error: BaseException) -> str:
    return " ".join(str(error).split()) if isinstance(error, UgnaError) else \
        f"{type(error).__name__}: {error}"


def free_port() -> int:
    """A TCP port free on localhost now (for a one-machine run's rendezvous)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def backend_for(device_type: str) -> str:
    """The process-group backend of a device: NCCL on CUDA, gloo elsewhere."""
    return "nccl" if device_type == "cuda" else "gloo"


def init_process_group(world: World, device_type: str) -> None:
    """Join the run's process group (``env://`` rendezvous) once; a no-op for one process."""
    import torch
    import torch.distributed as dist

    if not world.distributed or dist.is_initialized():
        return
    if device_type == "cuda":
        torch.cuda.set_device(world.local_rank)  # NCCL collectives run on this rank's GPU
    dist.init_process_group(backend_for(device_type), rank=world.rank, world_size=world.size,
                            timeout=timedelta(minutes=COLLECTIVE_TIMEOUT_MIN))


def destroy_process_group() -> None:
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def _spawned(local_rank: int, nproc: int, port: int, fn: Callable, args: tuple) -> None:
    os.environ.update({"RANK": str(local_rank), "WORLD_SIZE": str(nproc),
                       "LOCAL_RANK": str(local_rank), "LOCAL_WORLD_SIZE": str(nproc),
                       "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)})
    fn(*args)


def launch_local(fn: Callable, args: tuple, nproc: int) -> None:
    """Run ``fn(*args)`` in `nproc` new processes on this machine (`torch.multiprocessing`
    spawn: a fresh interpreter each, so CUDA is safe), with the torchrun environment set for
    `World.from_env`. Returns when all have finished; when one fails the others are ended
    and one `UgnaError` says which rank failed and how (its own message went to stderr).
    A killed parent takes its children with it (spawn sets their parent-death signal)."""
    import torch.multiprocessing as mp

    try:
        mp.start_processes(_spawned, args=(nproc, free_port(), fn, args), nprocs=nproc,
                           join=True, start_method="spawn")
    except mp.ProcessRaisedException as e:
        last = ([line for line in str(e).strip().splitlines() if line.strip()] or ["?"])[-1]
        if last.startswith("ugna.errors."):  # a UgnaError: its message is the whole story
            last = last.split(": ", 1)[-1]
        raise UgnaError(f"rank {e.error_index} of {nproc} failed: {last}") from None
    except mp.ProcessExitedException as e:
        raise UgnaError(f"rank {e.error_index} of {nproc} exited with code {e.exit_code}"
                        f"{f' ({e.signal_name})' if e.signal_name else ''}") from None


def rank_threads(world: World, configured: int, cpu_count: int | None = None) -> int:
    """Torch / faiss threads of one rank of a distributed run: `configured`
    (``train.rank_threads``) when > 0, else the cores this process may use shared by the
    run's processes on this machine (at least 1)."""
    if configured > 0:
        return configured
    if cpu_count is None:
        cpu_count = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                     else os.cpu_count() or 1)
    return max(1, cpu_count // max(1, world.local_size))
