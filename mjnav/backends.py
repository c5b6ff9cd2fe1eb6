"""Where a suite's trials run: spawn processes on this machine, or Ray tasks on a cluster.

    from mjnav import backends, experiments
    experiments.run_suite("paper", "results/paper", backends.RayBackend(address="auto"))

A backend runs :func:`mjnav.experiments.run_trial` for each trial it is given and hands the
result dicts back; it writes nothing itself beyond what run_trial writes under
``ROOT/trials/ID`` (checkpoints, episodes, the trial's log).  The driver,
:func:`~mjnav.experiments.run_suite`, writes ``result.json`` and ``summary.csv``.  The
interface, used by the driver in this order:

* ``open(trials)``: prepare for these trials (start or join a cluster, size the pool);
* ``describe()``: a few words for the log;
* ``has_room(trial)`` / ``submit(trial, root)``: start the next trial while there is room;
* ``running()``: how many started trials have not been handed back;
* ``next_result()``: block until one finishes; returns ``(trial, result)``;
* ``close(cancel)``: stop what still runs (``cancel``) and release the resources.

Each trial process keeps to one torch thread per process: the training's Hogwild workers and
the evaluation's worker processes are started with "spawn" (by :mod:`mjnav.train` and
:mod:`mjnav.evaluate`), and ``OMP_NUM_THREADS=1`` is set for them.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from multiprocessing import connection

from mjnav.checks import check_int
from mjnav.experiments import Trial, run_trial
from mjnav.processes import exit_with_parent

INTERRUPT_GRACE_S = 2.0  # close(cancel=True): time for trials already interrupted to react.
TERMINATE_WAIT_S = 30.0  # close(cancel=True): how long a trial may take to save and exit.


def _failure(message: str) -> dict:
    return {"status": "failed", "error": message, "rows": [], "checkpoint": None,
            "attention": [], "elapsed_s": None}


def _prepare_trial_process() -> None:
    """What every process that runs a trial sets first: one thread for the math libraries of
    the worker processes it starts (they inherit the environment)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"


# ---- local -----------------------------------------------------------------------------------
def _trial_process(trial: Trial, root: str, conn) -> None:
    """The body of a local trial process: run the trial, send its result, exit."""
    _prepare_trial_process()
    exit_with_parent()
    result = run_trial(trial, root, capture_output=True)
    conn.send(result)
    conn.close()


class LocalBackend:
    """Each trial in its own "spawn" process on this machine.

    By default trials start while the CPUs they keep busy (:attr:`Trial.cpus
    <mjnav.experiments.Trial.cpus>`: workers + 1 for training, workers for an evaluation) fit
    in ``cpus`` (default: this machine's count), and always one at least: with training trials
    alone that is ``max(1, cpu_count // (workers + 1))`` at a time.  ``parallel`` runs exactly
    that many at a time instead.
    """

    def __init__(self, parallel: int | None = None, cpus: int | None = None):
        for name, value in (("parallel", parallel), ("cpus", cpus)):
            if value is not None:
                check_int(name, value, 1)
        self.parallel = parallel
        self.cpus = cpus or os.cpu_count() or 1
        self._running: dict = {}  # receiving end of the pipe -> (trial, process)

    def describe(self) -> str:
        if self.parallel:
            return f"local, {self.parallel} trial(s) at a time"
        return f"local, trials as they fit in {self.cpus} CPUs"

    def open(self, trials) -> None:
        pass

    def has_room(self, trial: Trial) -> bool:
        if self.parallel:
            return len(self._running) < self.parallel
        busy = sum(t.cpus for t, _ in self._running.values())
        return not self._running or busy + trial.cpus <= self.cpus

    def running(self) -> int:
        return len(self._running)

    def submit(self, trial: Trial, root) -> None:
        ctx = multiprocessing.get_context("spawn")
        receive, send = ctx.Pipe(duplex=False)
        process = ctx.Process(target=_trial_process, args=(trial, str(root), send),
                              name=f"mjnav-trial-{trial.id}")
        process.start()
        send.close()  # Ours; so that the child's exit shows as end-of-file.
        self._running[receive] = (trial, process)

    def next_result(self) -> tuple[Trial, dict]:
        if not self._running:
            raise RuntimeError("no trial is running")
        receive = connection.wait(list(self._running))[0]
        trial, process = self._running.pop(receive)
        try:
            result = receive.recv()
        except EOFError:
            process.join()
            result = _failure(f"the trial process exited with status {process.exitcode} before "
                              "reporting a result (killed by a signal, or out of memory?)")
        finally:
            receive.close()
        process.join(timeout=TERMINATE_WAIT_S)
        if process.is_alive():
            process.kill()
            process.join()
        return trial, result

    def close(self, cancel: bool = False) -> None:
        """Stops the trial processes still running, as Ctrl-C does: training saves its
        checkpoint, evaluation keeps its finished episodes.

        After Ctrl-C in a terminal the trial processes got the SIGINT too: they are given
        :data:`INTERRUPT_GRACE_S` to start stopping, then SIGINT is sent to those still
        running (a training saving its checkpoint ignores it), then they have
        :data:`TERMINATE_WAIT_S` before SIGKILL.
        """
        processes = [p for _, p in self._running.values()]

        def wait(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            for p in processes:
                p.join(timeout=max(0.0, deadline - time.monotonic()))

        if any(p.is_alive() for p in processes):
            wait(INTERRUPT_GRACE_S)
            for p in processes:
                if p.is_alive():
                    os.kill(p.pid, signal.SIGINT)
            wait(TERMINATE_WAIT_S)
            for p in processes:
                if p.is_alive():
                    p.kill()
                    p.join()
        for receive in self._running:
            receive.close()
        self._running.clear()


# ---- Ray -------------------------------------------------------------------------------------
def import_ray():
    """Imports Ray, or raises ValueError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ValueError("the Ray backend needs Ray, an optional extra: "
                         "pip install 'mjnav[ray]'") from None
    return ray


def _ray_trial(trial: Trial, root: str) -> dict:
    """The body of a Ray task: run the trial in this Ray worker, return its result."""
    _prepare_trial_process()
    return run_trial(trial, root, capture_output=True)


class RayBackend:
    """Each trial one Ray task with ``num_cpus = workers + 1``; Ray places them on the cluster.

    ``address``: None starts a local Ray cluster (unless Ray is already initialised in this
    process, or RAY_ADDRESS says where one is), ``"auto"`` joins the cluster this machine is
    part of, ``"ray://HOST:PORT"`` connects through the Ray client.  ``parallel`` caps the
    trials submitted at once (default: all; Ray queues what does not fit).

    The results directory should be on a filesystem that every node shares (NFS, a mounted
    bucket): the checkpoints and episode files are written where the trial ran.  The rows come
    back to the driver with each task's result either way.  mjnav must be installed on every
    node.
    """

    def __init__(self, address: str | None = None, parallel: int | None = None,
                 init_kwargs: dict | None = None):
        if parallel is not None:
            check_int("parallel", parallel, 1)
        self.address, self.parallel = address, parallel
        self.init_kwargs = dict(init_kwargs or {})
        self._refs: dict = {}  # ObjectRef -> trial
        self._owns_ray = False
        self._remote = None

    def describe(self) -> str:
        return f"ray ({self.address or 'local cluster'})"

    def open(self, trials) -> None:
        ray = import_ray()
        if not ray.is_initialized():
            ray.init(address=self.address, **self.init_kwargs)
            self._owns_ray = True
        need = max((t.cpus for t in trials), default=1)
        try:
            biggest = max((n.get("Resources", {}).get("CPU", 0) for n in ray.nodes()
                           if n.get("Alive")), default=0)
        except Exception:  # noqa: BLE001 - some clients cannot list nodes; Ray will queue.
            biggest = None
        if biggest is not None and need > biggest:
            raise ValueError(f"a trial needs {need} CPUs (workers + 1) but the largest node of "
                             f"the Ray cluster has {biggest:g}; lower 'workers' in the preset")
        self._remote = ray.remote(max_retries=0)(_ray_trial)

    def has_room(self, trial: Trial) -> bool:
        return self.parallel is None or len(self._refs) < self.parallel

    def running(self) -> int:
        return len(self._refs)

    def submit(self, trial: Trial, root) -> None:
        ref = self._remote.options(num_cpus=trial.cpus,
                                   name=f"mjnav-trial-{trial.id}").remote(trial, str(root))
        self._refs[ref] = trial

    def next_result(self) -> tuple[Trial, dict]:
        ray = import_ray()
        if not self._refs:
            raise RuntimeError("no trial is running")
        ready, _ = ray.wait(list(self._refs), num_returns=1)
        trial = self._refs.pop(ready[0])
        try:
            result = ray.get(ready[0])
        except Exception as exc:  # noqa: BLE001 - the task or its worker died: a failed trial.
            result = _failure(f"the Ray task failed: {type(exc).__name__}: {exc}")
        return trial, result

    def close(self, cancel: bool = False) -> None:
        """Cancels the tasks still running (a KeyboardInterrupt in each), then lets Ray go."""
        if self._refs:
            ray = import_ray()
            refs = list(self._refs)
            for ref in refs:
                ray.cancel(ref, force=False)
            ray.wait(refs, num_returns=len(refs), timeout=TERMINATE_WAIT_S)  # Let them save.
            self._refs.clear()
        if self._owns_ray:
            import_ray().shutdown()
            self._owns_ray = False


BACKENDS = ("local", "ray")


def make_backend(name: str, address: str | None = None, parallel: int | None = None):
    """The backend called ``name`` ("local" or "ray"); ``address`` applies to Ray only."""
    if name == "local":
        if address is not None:
            raise ValueError("--address applies to the ray backend only")
        return LocalBackend(parallel)
    if name == "ray":
        import_ray()  # Fail now, with the install hint.
        return RayBackend(address=address, parallel=parallel)
    raise ValueError(f"unknown backend {name!r}; backends: {', '.join(BACKENDS)}")
