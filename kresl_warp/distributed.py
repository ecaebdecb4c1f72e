"""Training on several processes of one machine: torchrun ranks on GPUs (NCCL) or on the CPU (gloo).

``kresl train --gpus N`` runs one process per GPU; ``kresl train --device cpu --procs N`` runs N
processes on the CPU, ``--envs`` split between them. Both re-run the same ``kresl train`` command
under ``torch.distributed.run`` (:func:`launch`); every rank builds its own env and PPO, and
rsl-rl-lib averages the gradients (and the adaptive-LR KL and the observation normaliser's
statistics) over the ranks, so all ranks hold the same weights after every update. Rank 0 owns
the run directory; rank ``r > 0`` writes into ``out/.rank{r}``.

rsl-rl-lib's ``OnPolicyRunner`` only knows NCCL on ``cuda:LOCAL_RANK``; :func:`make_runner` gives a
runner whose process group on the CPU is gloo (Warp's CPU device runs kernels on one thread, so
ranks are how a CPU training run uses more than one core).

Success criteria (tests/test_distributed.py): two CPU ranks (gloo) train a couple of iterations
through ``kresl train --procs 2`` and end with identical actor and critic weights that differ
from the initial ones.

Runs: ``kresl train --device cpu --procs 2 --envs 256 --kernel kernel.pt --out runs/cpu``
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass


@dataclass(frozen=True)
class Rank:
    """This process's place in a torchrun job."""

    rank: int
    """Global rank (0 owns the run directory)."""
    local_rank: int
    world_size: int


def current_rank() -> Rank | None:
    """This process's rank inside a torchrun job of several processes, else None."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and "LOCAL_RANK" in os.environ:
        return Rank(int(os.environ.get("RANK", "0")), int(os.environ["LOCAL_RANK"]), world)
    return None


def launch(nproc: int, cpu: bool, argv: list[str] | None = None) -> int:
    """Re-run ``kresl train`` (``argv``, default this process's arguments) under torchrun with
    ``nproc`` processes on this machine (:func:`torchrun`); returns torchrun's exit code.

    On the CPU every rank runs torch on one thread (``OMP_NUM_THREADS=1``): the networks are small
    and the ranks themselves fill the cores."""
    argv = sys.argv[1:] if argv is None else argv
    cmd = [sys.executable, "-m", "kresl_warp.distributed", "--standalone", f"--nproc_per_node={nproc}",
           "-m", "kresl_warp.cli.app", *argv]
    env = dict(os.environ)
    if cpu:
        env["OMP_NUM_THREADS"] = "1"
    else:
        env["NCCL_NVLS_ENABLE"] = env.get("NCCL_NVLS_ENABLE", "0")
    # Ctrl-C (the terminal's, or GNU timeout's, sent to the whole process group) reaches the ranks
    # themselves: they stop together after the iteration and save. This process and torchrun only
    # wait for them, as a shell would: torchrun's own handler for SIGINT would send the ranks a
    # second one while they save, which aborts them (_StopOnSigint), and print a traceback
    env["TORCHELASTIC_SIGNALS_TO_HANDLE"] = "SIGTERM,SIGHUP,SIGQUIT"
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        return subprocess.call(cmd, env=env)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def make_runner(env, train_cfg: dict, device: str):
    """rsl-rl-lib's ``OnPolicyRunner`` for ``env`` on ``device`` (no log directory); inside a CPU
    torchrun job its process group is gloo instead of rsl-rl's NCCL on ``cuda:LOCAL_RANK``."""
    from rsl_rl.runners import OnPolicyRunner

    if not str(device).startswith("cpu") or current_rank() is None:
        return OnPolicyRunner(env, train_cfg, log_dir=None, device=device)
    return _CpuRunner(env, train_cfg, log_dir=None, device=device)


def _cpu_runner_class():
    import torch
    from rsl_rl.runners import OnPolicyRunner

    class CpuRunner(OnPolicyRunner):
        """``OnPolicyRunner`` whose distributed setup is gloo on the CPU."""

        def _configure_multi_gpu(self) -> None:
            r = current_rank()
            self.gpu_world_size = r.world_size
            self.is_distributed = True
            self.gpu_local_rank = r.local_rank
            self.gpu_global_rank = r.rank
            # rsl-rl's name for it; the PPO reads ranks and world size from here
            self.cfg["multi_gpu"] = {"global_rank": r.rank, "local_rank": r.local_rank, "world_size": r.world_size}
            if not torch.distributed.is_initialized():
                torch.distributed.init_process_group(backend="gloo", rank=r.rank, world_size=r.world_size)

    return CpuRunner


def _CpuRunner(*args, **kwargs):  # noqa: N802 - built lazily so importing this module needs no rsl-rl
    return _cpu_runner_class()(*args, **kwargs)


def all_agree(flag: bool) -> bool:
    """True when ``flag`` is true on every rank (one all-reduce; ``flag`` itself outside a job)."""
    import torch

    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return bool(flag)
    t = torch.tensor([1 if flag else 0], dtype=torch.int32)
    if torch.distributed.get_backend() == "nccl":
        t = t.cuda()
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MIN)
    return bool(t.item())


def all_sum(*values: float) -> tuple[float, ...]:
    """``values`` summed over every rank (one all-reduce; the values themselves outside a job)."""
    import torch

    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return tuple(float(v) for v in values)
    t = torch.tensor([float(v) for v in values], dtype=torch.float64)
    if torch.distributed.get_backend() == "nccl":
        t = t.cuda()
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.SUM)
    return tuple(float(v) for v in t.cpu())


def shutdown() -> None:
    """Leave the process group, if this process joined one (end of a distributed run)."""
    import torch

    if torch.distributed.is_available() and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def torchrun() -> None:
    """``torch.distributed.run`` (this module's ``__main__``), quiet where the ranks have said why
    they stopped: when a rank exits with :data:`~kresl_warp.errors.BAD_INPUT_EXIT` (its one-line error is printed)
    or with :data:`~kresl_warp.errors.INTERRUPTED_EXIT` after a Ctrl-C (its ``interrupted:`` line says what it saved),
    torchrun's own log lines, traceback and failure report are left out and this process exits
    with that code too; so it does when torchrun itself is stopped by a signal (SIGTERM: it stops
    the ranks). Any other failure prints torchrun's report and exits with the rank's code. SIGINT
    is the ranks' alone (see :func:`launch`): this process ignores it."""
    import logging

    from torch.distributed.elastic.multiprocessing.api import SignalException
    from torch.distributed.elastic.multiprocessing.errors import ChildFailedError
    from torch.distributed.run import main

    from kresl_warp.errors import BAD_INPUT_EXIT, INTERRUPTED_EXIT

    for name in list(logging.root.manager.loggerDict):  # each sets its own level when created
        if name.startswith("torch.distributed"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
    if "SIGINT" not in os.environ.get("TORCHELASTIC_SIGNALS_TO_HANDLE", "SIGINT"):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        main()
    except ChildFailedError as exc:
        codes = [f.exitcode for f in exc.failures.values()]
        for quiet in (BAD_INPUT_EXIT, INTERRUPTED_EXIT):
            if quiet in codes:
                sys.exit(quiet)
        print(exc, file=sys.stderr)
        sys.exit(next((c for c in codes if c and c > 0), 1))
    except SignalException as exc:
        sys.exit(128 + int(exc.sigval))


if __name__ == "__main__":
    torchrun()
