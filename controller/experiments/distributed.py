"""Independent runs on Ray: `rescue-ctl experiment --ray` and `rescue-ctl sweep --ray`.

Every run (train one learner on one setting and seed, then evaluate it; or
evaluate one heuristic) is a Ray task pinned to one CPU with torch on one
thread. A worker trains in a temporary folder of its own and returns the run
folder's files and the evaluation metrics; the driver writes them under
`--out`/runs/ and files the metrics. So `--out` need not be shared between
nodes, and only the driver's machine holds results. Runs already in
out/runs/ are not sent again (the run cache decides), and the figure is built
afterwards by the sequential code from the cache, so `--ray` writes the same
CSV and tables as the sequential path.

A failed task is reported with its run id and its error and retried once; the
sweep goes on and `SweepFailed` is raised at the end. Ctrl-C cancels the tasks
in flight; finished runs stay in out/runs/.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import tempfile
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the experiments import torch: not at the command line's start
    from .plan import RunTask
    from .runs import Budget, Context

ROOT = Path(__file__).resolve().parents[2]
"""The checkout that holds `controller` (on the PYTHONPATH of a local Ray's workers)."""

_HOST_PORT = re.compile(r"^(?:ray://)?(?P<host>[A-Za-z0-9_.\-]+|\[[0-9a-fA-F:]+\]):(?P<port>\d{1,5})$")


class ClusterProblem(ValueError):
    """Bad input for a distributed sweep: an address, a grid, a cluster without the project (exit 2)."""


class SweepFailed(RuntimeError):
    """Some runs failed twice; the others finished and are kept. The command line turns it into
    exit code 1 (the message is logged before it is raised)."""


def is_address(token: str) -> bool:
    """Whether a command-line token is a value for `--ray` (and not the next argument)."""
    return token in ("local", "auto") or token.startswith("ray://") or bool(_HOST_PORT.match(token))


def check_address(address: str) -> str | None:
    """`local` → None (a Ray started here); `auto`, HOST:PORT, ray://HOST:PORT as given.
    An address that names a host and port must answer a TCP connection."""
    if address == "local":
        return None
    if address == "auto":
        return address
    m = _HOST_PORT.match(address)
    if m is None:
        raise ClusterProblem(f"--ray {address!r}: expected nothing (a local Ray), auto, HOST:PORT or ray://HOST:PORT")
    host, port = m["host"].strip("[]"), int(m["port"])
    try:
        socket.create_connection((host, port), timeout=3).close()
    except OSError as exc:
        raise ClusterProblem(
            f"--ray {address}: no Ray cluster answers at {host}:{port} ({exc.strerror or exc})"
        ) from None
    return address


class Cluster:
    """A Ray connection for one sweep: checks that every node of a cluster imports this project."""

    def __init__(self, address: str, code_version: str):
        self.address = check_address(address)
        self.code_version = code_version

    def __enter__(self):
        try:
            import ray
        except ImportError:
            raise ClusterProblem("--ray needs Ray: pip install -e '.[ray]'") from None
        self.ray = ray
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        env = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
        kw = {}
        if self.address is None:  # a Ray of our own on this machine: its workers import this checkout
            path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
            env["env_vars"]["PYTHONPATH"] = path
            kw = dict(include_dashboard=False)  # Ray counts the CPUs (and a container's limit)
        # on a cluster the nodes import what their `ray start` environment has (_probe checks)
        try:
            ray.init(
                address=self.address,
                runtime_env=env,
                log_to_driver=False,
                logging_level="ERROR",
                configure_logging=True,
                **kw,
            )
        except Exception as exc:  # ConnectionError, RuntimeError, ValueError: one line for the user
            raise ClusterProblem(f"--ray {self.address or 'local'}: cannot join: {_one_line(exc)}") from None
        if self.address is not None:  # a local Ray runs this checkout: nothing to check, no worker to wait for
            try:
                self._probe()
            except BaseException:
                ray.shutdown()
                raise
        self.cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        return self

    def _probe(self) -> None:
        ray = self.ray
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        def version() -> tuple[str, str]:  # pickled by value: it runs even where imports fail
            import socket as s

            try:
                import controller.experiments.runs  # noqa: F401  what the workers run
                from policies.checkpoint import code_version
            except ImportError as exc:
                return s.gethostname(), f"import failed: {exc}"
            return s.gethostname(), code_version()

        probe = ray.remote(num_cpus=1, max_retries=0)(version)
        nodes = [n["NodeID"] for n in ray.nodes() if n.get("Alive")]
        refs = [
            probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n, soft=False)).remote() for n in nodes
        ]
        try:
            answers = ray.get(refs, timeout=120)
        except Exception as exc:
            raise ClusterProblem(f"--ray: the cluster did not run a check task: {_one_line(exc)}") from None
        for host, version_ in answers:
            if version_.startswith("import failed"):
                raise ClusterProblem(
                    f"--ray: node {host} cannot import rescue-ctl ({version_}); "
                    "install it there: pip install -e '.[ray]'"
                )
            if version_ != self.code_version:
                raise ClusterProblem(
                    f"--ray: node {host} runs rescue-ctl {version_}, this driver "
                    f"{self.code_version}; runs would not match the run cache"
                )

    def __exit__(self, *exc) -> None:
        self.ray.shutdown()


def execute(task: RunTask, budget: Budget, code_version: str) -> dict:
    """Run one task in a folder of its own; return the run folder's files and the metrics."""
    import torch

    from .runs import Context, Run

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory(prefix="rescue-ctl-run-") as tmp:
            ctx = Context(Path(tmp), budget, (task.seed,), lambda m: None, code_version=code_version)
            files, metrics = {}, None
            if not task.learned:
                return {"files": files, "metrics": ctx.evaluate(task.scenario, task.method, task.seed)}
            if task.policy is None:
                run = ctx.train(task.scenario, task.method, task.seed, task.overrides, task.checkpoints)
                files = {str(p.relative_to(run.dir)): p.read_bytes() for p in sorted(run.dir.rglob("*")) if p.is_file()}
            else:  # cached run: evaluate only
                _, run_dir = ctx.run_key(task.scenario, task.method, task.seed, task.overrides, task.checkpoints)
                run_dir.mkdir(parents=True)
                (run_dir / "policy.pt").write_bytes(task.policy)
                run = Run(task.method, task.seed, run_dir, {})
            if task.evaluate:
                metrics = ctx.evaluate(task.scenario, run, task.seed)
            return {"files": files, "metrics": metrics}
    finally:
        torch.set_num_threads(threads)


def file_result(ctx: Context, task: RunTask, result: dict) -> None:
    """Write a task's run folder under ctx.out/runs/ and remember its evaluation."""
    if not task.learned:
        ctx.remember(task.scenario, task.method, task.seed, result["metrics"])
        return
    if result["files"]:  # written aside, then renamed: Ctrl-C never leaves half a run folder
        run_dir = ctx.out / "runs" / task.run_id
        partial = run_dir.with_name(run_dir.name + ".partial")
        for old in (partial, run_dir):
            if old.exists():
                shutil.rmtree(old)
        for rel, data in result["files"].items():
            (partial / rel).parent.mkdir(parents=True, exist_ok=True)
            (partial / rel).write_bytes(data)
        partial.rename(run_dir)
    run = ctx.cached(task.scenario, task.method, task.seed, task.overrides, task.checkpoints)
    if run is None:
        raise RuntimeError(f"run {task.run_id}: the worker's run does not match this driver's run key")
    if result["metrics"] is not None:
        ctx.remember(task.scenario, run, task.seed, result["metrics"])


def run_tasks(
    tasks: Sequence[RunTask], ctx: Context, address: str | None, log: Callable[[str], None], label: str = "runs"
) -> list[tuple[RunTask, str]]:
    """Run `tasks` on Ray (`address`: local, auto, HOST:PORT, ray://HOST:PORT) or, with None,
    one after another here; file each result as it arrives. Returns the tasks that failed
    twice, with their errors."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True, soft_wrap=True)
    columns = (
        TextColumn(label),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("running {task.fields[running]} · done {task.fields[done]} · failed {task.fields[failed]}"),
        TimeElapsedColumn(),
    )
    state = {"done": 0, "failed": [], "tries": {}}
    if not tasks:
        return []
    cluster = Cluster(address, ctx.code_version) if address is not None else None
    with cluster or _Here() as where, Progress(*columns, console=console, disable=not console.is_terminal) as bar:
        where_ = f"on Ray ({where.cpus} CPUs)" if cluster else "here, one after another"
        to_train = sum(t.learned and t.policy is None for t in tasks)
        log(f"{label}: {len(tasks)} runs {where_}: {to_train} to train, {len(tasks) - to_train} to evaluate only")
        job = bar.add_task(label, total=len(tasks), running=0, done=0, failed=0)

        def finished(task: RunTask, result: dict | None, error: str | None, running: int) -> bool:
            """File a result or count a failure; True when the task should be tried again."""
            retry = False
            if error is None:
                file_result(ctx, task, result)
                state["done"] += 1
                log(f"  done {task.run_id} ({state['done']}/{len(tasks)})")
            elif state["tries"].setdefault(task.run_id, 0) == 0:
                state["tries"][task.run_id] = 1
                log(f"  run {task.run_id} failed: {error}; retrying once")
                retry = True
            else:
                state["failed"].append((task, error))
                log(f"  run {task.run_id} failed again: {error}; the sweep goes on without it")
            bar.update(
                job,
                completed=state["done"] + len(state["failed"]),
                running=running,
                done=state["done"],
                failed=len(state["failed"]),
            )
            return retry

        if cluster is None:
            _sequential(tasks, ctx, finished, lambda n: bar.update(job, running=n), log)
        else:
            _on_ray(cluster, tasks, ctx, finished, lambda n: bar.update(job, running=n), log)
    return state["failed"]


class _Here:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass


def _sequential(tasks, ctx, finished, running, log) -> None:
    queue = deque(tasks)
    try:
        while queue:
            task = queue.popleft()
            running(1)
            try:
                result, error = execute(task, ctx.budget, ctx.code_version), None
            except Exception as exc:
                result, error = None, _one_line(exc)
            if finished(task, result, error, 0):
                queue.appendleft(task)
    except KeyboardInterrupt:
        log(f"interrupted: {len(queue) + 1} runs not finished; finished runs are kept under {ctx.out / 'runs'}")
        raise


def _on_ray(cluster: Cluster, tasks, ctx, finished, running, log) -> None:
    ray = cluster.ray
    remote = ray.remote(num_cpus=1, max_retries=0)(execute)
    budget = ray.put(ctx.budget)
    queue, inflight = deque(tasks), {}
    try:
        while queue or inflight:
            # no more in flight than CPUs: what is in flight is running, and Ctrl-C has little to cancel
            while queue and len(inflight) < cluster.cpus:
                task = queue.popleft()
                inflight[remote.remote(task, budget, ctx.code_version)] = task
            running(len(inflight))
            ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
            for ref in ready:
                task = inflight.pop(ref)
                try:
                    result, error = ray.get(ref), None
                except ray.exceptions.RayError as exc:
                    result, error = None, _one_line(getattr(exc, "cause", None) or exc)
                if finished(task, result, error, len(inflight)):
                    queue.appendleft(task)
    except KeyboardInterrupt:
        for ref in inflight:
            ray.cancel(ref, force=True)
        log(
            f"interrupted: cancelled {len(inflight)} running and {len(queue)} queued runs; "
            f"finished runs are kept under {ctx.out / 'runs'}"
        )
        raise


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or "(no message)"
    return f"{type(exc).__name__}: {text[:300]}"


def raise_failures(failed: list[tuple[RunTask, str]], ctx: Context, log: Callable[[str], None]) -> None:
    """Log and raise SweepFailed when runs failed twice."""
    if failed:
        ids = ", ".join(t.run_id for t, _ in failed)
        exc = SweepFailed(
            f"{len(failed)} run(s) failed twice ({ids}); finished runs are kept under "
            f"{ctx.out / 'runs'}: fix the cause and rerun to resume"
        )
        log(f"rescue-ctl: {exc}")
        raise exc
