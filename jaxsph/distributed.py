"""Several processes (JAX's multi-controller runtime): joining a run, and a batch split over them.

    jaxsph run --all --coordinator 10.0.0.1:23456 --num-processes 2 --process-id 0   # host A
    jaxsph run --all --coordinator 10.0.0.1:23456 --num-processes 2 --process-id 1   # host B
    srun -n 8 jaxsph calibrate --model sph ...        # a cluster manager's environment

**Joining (`join`).** Every process of a run starts the same command; the launch comes from
`--coordinator HOST:PORT --num-processes N --process-id I`, else the environment variables
JAXSPH_COORDINATOR, JAXSPH_NUM_PROCESSES and JAXSPH_PROCESS_ID (else JAX_COORDINATOR_ADDRESS,
JAX_NUM_PROCESSES, JAX_PROCESS_ID), else a cluster manager's environment (SLURM, Open MPI, ...:
JAX's own detection). Before JAX's runtime is started the processes meet in a short handshake of
their own on the coordinator's port: JAX's runtime ends a process that cannot join (a missing
process, a wrong count) by aborting it from C++ after its timeout, with a stack trace and no
reason a user can act on. The handshake checks that N processes with distinct ids 0 .. N-1
arrive within `--join-timeout` seconds (default 45), each with the same N, the same options and
the same versions, and otherwise every process that got that far ends with the reason
(`LaunchError`, exit 2). On CPUs the processes' collectives use gloo.

**The batch (`Split`).** The members of a batch never interact, so each process runs its own
contiguous slice of them with the ordinary one-process program (no array inside a compiled
program spans processes). `jaxsph.simulate` gathers the slices' results after every chunk, so
that its host loop (status flags, capacity regrowth, the callback's diagnostics and
checkpoints) sees the whole batch on every process and takes the same decisions everywhere;
each member's result is the one-process run's. Slices are padded to equal sizes with copies of
one of their members, dropped when gathered.

**Outputs** are written by process 0 (`is_main`); the others print nothing to stdout.
`--resume` needs the run's files where every process can read them (a shared filesystem).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import socket
import sys
import time
import zlib

import numpy as np

DEFAULT_JOIN_TIMEOUT = 45.0  # [s] a bad launch ends within this (plus start-up): goal 60 s
ENV = {"coordinator": ("JAXSPH_COORDINATOR", "JAX_COORDINATOR_ADDRESS"),
       "num_processes": ("JAXSPH_NUM_PROCESSES", "JAX_NUM_PROCESSES"),
       "process_id": ("JAXSPH_PROCESS_ID", "JAX_PROCESS_ID")}


class LaunchError(ValueError):
    """A multi-process launch that cannot go ahead; the message says why and what to change."""


class DesyncError(ValueError):
    """The processes of a run hold different inputs (e.g. a --resume file one of them lacks)."""


@dataclasses.dataclass(frozen=True)
class Launch:
    """Where and as what this process joins: HOST:PORT of process 0's coordinator, the number
    of processes, this process's id, and where these came from (for messages)."""

    coordinator: str | None
    num_processes: int | None
    process_id: int | None
    source: str  # "options", "environment" or "cluster"
    join_timeout: float = DEFAULT_JOIN_TIMEOUT

    @property
    def host_port(self) -> tuple[str, int]:
        host, _, port = self.coordinator.rpartition(":")
        return host.strip("[]"), int(port)


def add_options(parser) -> None:
    """The command line's options of a multi-process run (jaxsph run and calibrate)."""
    g = parser.add_argument_group("several processes (docs/multihost.md)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="join a multi-process run whose process 0 runs on HOST and listens on"
                        " PORT (default: $JAXSPH_COORDINATOR, or a cluster manager's"
                        " environment; none: one process)")
    g.add_argument("--num-processes", type=int, default=None, metavar="N",
                   help="the run's number of processes (default: $JAXSPH_NUM_PROCESSES or the"
                        " cluster manager's)")
    g.add_argument("--process-id", type=int, default=None, metavar="I",
                   help="this process's id, 0 .. N-1; process 0 writes the outputs (default:"
                        " $JAXSPH_PROCESS_ID or the cluster manager's)")
    g.add_argument("--join-timeout", type=float, default=None, metavar="SECONDS",
                   help="a process that cannot meet the others within this many s ends with"
                        f" exit code 2 (default: $JAXSPH_JOIN_TIMEOUT or {DEFAULT_JOIN_TIMEOUT:g})")


def launch_of(args=None, environ=None) -> Launch | None:
    """The launch that the options, the environment or a cluster manager describe; None: one
    process. Raises LaunchError for an incomplete or malformed one."""
    environ = os.environ if environ is None else environ
    given = {k: getattr(args, k, None) for k in ENV}
    source = "options" if any(v is not None for v in given.values()) else None
    for key, names in ENV.items():
        if given[key] is None:
            given[key] = next((environ[n] for n in names if environ.get(n)), None)
            if given[key] is not None:
                source = source or "environment"
    timeout = getattr(args, "join_timeout", None)
    if timeout is None:
        timeout = _number(environ.get("JAXSPH_JOIN_TIMEOUT", DEFAULT_JOIN_TIMEOUT),
                          "JAXSPH_JOIN_TIMEOUT", float)
    if not (np.isfinite(timeout) and timeout > 0):
        raise LaunchError(f"--join-timeout {timeout:g} must be a positive number of seconds"
                          " (e.g. 45)")
    if source is None:
        cluster = _cluster_launch()
        if cluster is None:
            return None
        return dataclasses.replace(cluster, join_timeout=float(timeout))
    n = _number(given["num_processes"], "--num-processes", int)
    i = _number(given["process_id"], "--process-id", int)
    coordinator = given["coordinator"]
    if n == 1 and i in (None, 0):  # (one process, say inside a cluster's allocation)
        return None
    if None in (coordinator, n, i):
        cluster = _cluster_launch()
        if cluster is not None:  # the cluster manager's values fill in what was not given
            coordinator = coordinator or cluster.coordinator
            n = cluster.num_processes if n is None else n
            i = cluster.process_id if i is None else i
    missing = [f"--{k.replace('_', '-')}" for k, v in
               (("coordinator", coordinator), ("num_processes", n), ("process_id", i)) if v is None]
    if missing:
        raise LaunchError(f"a multi-process run needs {', '.join(missing)} too (or the"
                          f" variables {', '.join(ENV[k][0] for k in ENV)}), e.g. --coordinator"
                          " 10.0.0.1:23456 --num-processes 2 --process-id 0")
    host, sep, port = str(coordinator).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LaunchError(f"--coordinator {coordinator!r}: expected HOST:PORT, the address of"
                          " process 0's host and a free port (e.g. 10.0.0.1:23456)")
    if n < 1:
        raise LaunchError(f"--num-processes {n}: need at least one process")
    if not 0 <= i < n:
        raise LaunchError(f"--process-id {i}: the ids of {n} processes are 0 .. {n - 1}")
    return Launch(str(coordinator), n, i, source, float(timeout))


def _number(value, name, kind):
    if value is None or isinstance(value, kind):
        return value
    try:
        return kind(value)
    except (TypeError, ValueError):
        raise LaunchError(f"{name} {value!r}: expected a{'n integer' if kind is int else ' number'}"
                          ) from None


def _cluster_launch() -> Launch | None:
    """The launch a cluster manager's environment describes (JAX's own detection: SLURM, Open
    MPI, ...), or None: none, or one process."""
    try:  # (JAX's detection is not public API; without it a cluster's launch needs the options)
        from jax._src import clusters
    except ImportError:  # pragma: no cover
        return None
    env = next((e for e in clusters.ClusterEnv._cluster_types
                if not getattr(e, "opt_in_only_method", False) and _present(e)), None)
    if env is None:
        return None
    try:
        n = int(env.get_process_count())
        if n < 2:
            return None
        coordinator = env.get_coordinator_address(
            timeout_secs=int(DEFAULT_JOIN_TIMEOUT),
            override_coordinator_port=os.environ.get("JAX_COORDINATOR_PORT"))
        return Launch(coordinator, n, int(env.get_process_id()), f"cluster ({env.__name__})")
    except Exception as e:  # noqa: BLE001 - a broken environment is a launch error, said so
        raise LaunchError(f"the cluster manager's environment ({env.__name__}) does not describe"
                          f" a usable launch: {e}; give --coordinator, --num-processes and"
                          " --process-id instead") from None


def _present(env) -> bool:
    try:
        return bool(env.is_env_present())
    except Exception:  # noqa: BLE001
        return False


def signature(args) -> str:
    """A digest of the command's options other than this process's own (every process of a
    run must run the same command)."""
    d = {k: v for k, v in sorted(vars(args).items())
         if k not in ("process_id", "join_timeout", "coordinator")}
    return hashlib.sha256(json.dumps(d, default=str, sort_keys=True).encode()).hexdigest()[:16]


def join(launch: Launch | None, *, options: str = "", shutdown_timeout: int = 300) -> None:
    """Meets the other processes (the handshake, module docstring), then starts JAX's runtime
    (`jax.distributed.initialize`) and the collectives. Must run before any JAX computation.
    Raises LaunchError.

    Args:
      launch: from `launch_of` (None or one process: nothing to join).
      options: `signature` of the command every process runs (must agree).
      shutdown_timeout: at its exit a process waits this long [s] for the others to exit too
        (JAX's runtime then ends them all); a run that ends with a `barrier` waits no longer.
    """
    if launch is None or launch.num_processes == 1:
        return
    import jax

    deadline = time.monotonic() + launch.join_timeout
    hello = {"id": launch.process_id, "n": launch.num_processes, "options": options,
             "versions": _versions(), "host": socket.gethostname()}
    if launch.process_id == 0:
        _host_handshake(launch, hello, deadline)
    else:
        _guest_handshake(launch, hello, deadline)
    if "jax_cpu_collectives_implementation" in jax.config.values:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if "jax_enable_preemption_service" in jax.config.values:
        # (JAX's preemption service would catch SIGTERM and let the run go on: a scheduler's
        # or a user's kill ends the process, as in a one-process run; --resume continues)
        jax.config.update("jax_enable_preemption_service", False)
    left = max(5, int(deadline - time.monotonic()) + 5)
    jax.distributed.initialize(launch.coordinator, num_processes=launch.num_processes,
                               process_id=launch.process_id, initialization_timeout=left,
                               shutdown_timeout_seconds=int(shutdown_timeout))
    if jax.process_count() != launch.num_processes:  # pragma: no cover - the handshake checks
        raise LaunchError(f"JAX counts {jax.process_count()} processes, not"
                          f" {launch.num_processes}")
    # the first collective sets up the CPU collectives (gloo), which must then be reached by
    # every process within 30 s (measured): now, while they are in step, not at the first
    # chunk, which one process may reach minutes after another (a cold compilation cache)
    barrier("jaxsph joined")


def _versions() -> dict:
    import jax

    import jaxsph

    return {"jaxsph": jaxsph.__version__, "jax": jax.__version__,
            "python": ".".join(map(str, sys.version_info[:3]))}


def _send(conn, msg: dict) -> None:
    conn.sendall((json.dumps(msg) + "\n").encode())


def _receive(conn, deadline) -> dict | None:
    """One JSON line from `conn` before `deadline`; None: closed, timed out or not ours."""
    buf = b""
    while b"\n" not in buf:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        conn.settimeout(left)
        try:
            part = conn.recv(4096)
        except OSError:
            return None
        if not part:
            return None
        buf += part
        if len(buf) > 65536:
            return None
    try:
        msg = json.loads(buf.split(b"\n", 1)[0])
    except ValueError:
        return None
    return msg if isinstance(msg, dict) else None


def _listen(port: int):
    """A listening socket on `port` of every interface (IPv6 and IPv4 where possible)."""
    if socket.has_dualstack_ipv6():
        try:
            return socket.create_server(("", port), family=socket.AF_INET6, dualstack_ipv6=True)
        except OSError:
            pass
    return socket.create_server(("", port))


def _host_handshake(launch: Launch, hello: dict, deadline: float) -> None:
    """Process 0: listens on the coordinator's port until the N - 1 others have said hello,
    checks them, and answers each (the verdict is the same for all)."""
    _, port = launch.host_port
    try:
        server = _listen(port)
    except OSError as e:
        raise LaunchError(f"process 0 cannot listen on port {port} of this host"
                          f" ({socket.gethostname()}): {e.strerror or e}; choose another port in"
                          " --coordinator HOST:PORT (the same for every process)") from None
    n = launch.num_processes
    conns, seen, problem = [], {}, None  # seen: id -> the guest's hello
    try:
        while len(seen) < n - 1 and problem is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            server.settimeout(left)
            try:
                conn, _ = server.accept()
            except OSError:  # (a timeout included)
                break
            msg = _receive(conn, min(deadline, time.monotonic() + 5.0))
            if msg is None or "id" not in msg:  # (not one of ours: ignored)
                conn.close()
                continue
            conns.append(conn)
            problem = _check_guest(msg, hello, seen)
            seen.setdefault(msg["id"], msg)
        if problem is None and len(seen) < n - 1:
            absent = [i for i in range(1, n) if i not in seen]
            problem = (f"only {len(seen) + 1} of {n} processes joined within"
                       f" {launch.join_timeout:g} s (--join-timeout); missing process id(s)"
                       f" {', '.join(map(str, absent[:10]))}{' ...' if len(absent) > 10 else ''}."
                       f" Start all {n} with --num-processes {n}, ids 0 .. {n - 1}, and the same"
                       f" --coordinator {launch.coordinator}")
        for conn in conns:
            try:
                _send(conn, {"ok": problem is None, "problem": problem})
            except OSError:
                pass
        if problem is None:  # the guests close first (so that this port is free at once)
            for conn in conns:
                _receive(conn, time.monotonic() + 5.0)
    finally:
        for conn in conns:
            conn.close()
        server.close()
    if problem is not None:
        raise LaunchError(problem)


def _check_guest(msg: dict, hello: dict, seen: dict) -> str | None:
    i, n = msg.get("id"), hello["n"]
    where = f"process {i} (on {msg.get('host', '?')})"
    if msg.get("n") != n:
        return (f"{where} was started with --num-processes {msg.get('n')}, process 0 with {n};"
                " give every process the same count")
    if not isinstance(i, int) or not 0 < i < n:
        return f"{where}: process ids of {n} processes are 0 .. {n - 1}"
    if i in seen:
        return (f"two processes were started with --process-id {i} (on"
                f" {seen[i].get('host', '?')} and {msg.get('host', '?')}); give each its own")
    if msg.get("versions") != hello["versions"]:
        return f"{where} runs {msg.get('versions')}, process 0 {hello['versions']}"
    if msg.get("options") != hello["options"]:
        return (f"{where} was started with other options than process 0; every process of a run"
                " must run the same command (only --process-id differs)")
    return None


def _guest_handshake(launch: Launch, hello: dict, deadline: float) -> None:
    """Process I > 0: says hello to process 0 (retrying until it listens) and waits for the
    verdict."""
    host, port = launch.host_port
    last = None
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            why = f" (last: {last})" if last else ""
            raise LaunchError(f"no answer from process 0 at {launch.coordinator} within"
                              f" {launch.join_timeout:g} s (--join-timeout){why}: is process 0"
                              f" running, on that host, with the same --coordinator and"
                              f" --num-processes {launch.num_processes}?")
        try:
            conn = socket.create_connection((host, port), timeout=min(left, 5.0))
        except OSError as e:
            last = e.strerror or str(e)
            time.sleep(min(0.25, max(left, 0)))
            continue
        try:
            _send(conn, hello)
            verdict = _receive(conn, deadline)
        except OSError as e:
            last = e.strerror or str(e)
            conn.close()
            continue
        conn.close()
        if verdict is None:
            last = "process 0 closed the connection"
            continue  # (process 0 may still be starting: try again until the deadline)
        if not verdict.get("ok"):
            raise LaunchError(f"process 0 refused the launch: {verdict.get('problem')}")
        return


def process_count() -> int:
    """The processes of this run (`jax.process_count()`: 1 unless `join`, or the user's own
    `jax.distributed.initialize`, joined several). Starts JAX's backend: call it after `join`."""
    import jax

    return jax.process_count()


def process_index() -> int:
    import jax

    return jax.process_index()


def is_main() -> bool:
    """Whether this process writes the outputs (process 0, or the only one)."""
    return process_index() == 0


@dataclasses.dataclass(frozen=True)
class Split:
    """A batch of `size` members cut into `count` contiguous slices, one per process.

    Slice p holds members [p size // count, (p + 1) size // count), padded to `per` =
    ceil(size / count) members with copies of its first member (of member 0 where it is empty),
    so that every process runs the same compiled shapes.
    """

    size: int
    count: int
    index: int

    @classmethod
    def of(cls, size: int) -> Split | None:
        """This process's split of a batch of `size` members; None in a one-process run."""
        return None if process_count() < 2 else cls(size, process_count(), process_index())

    @property
    def per(self) -> int:
        return -(-self.size // self.count)

    def bounds(self, p: int) -> tuple[int, int]:
        return p * self.size // self.count, (p + 1) * self.size // self.count

    def rows(self) -> np.ndarray:
        """The members that this process runs, its padding included ([per] int)."""
        lo, hi = self.bounds(self.index)
        fill = lo if hi > lo else 0
        return np.concatenate([np.arange(lo, hi), np.full(self.per - (hi - lo), fill)])

    def local(self, tree):
        """This process's slice of every leaf's leading (member) axis (host numpy arrays: one
        copy each, where jax's indexing would run one small program per leaf)."""
        import jax

        rows = self.rows()
        return jax.tree.map(lambda a: np.asarray(a)[rows], tree)

    def gather(self, tree):
        """The whole batch from every process's slice (`local`'s shapes): leaves of leading
        size `size`, the padding dropped, the same on every process; jax arrays, as the
        one-process run's (host diagnostics on numpy arrays would round otherwise). One
        collective for the whole tree."""
        import jax
        from jax.experimental import multihost_utils

        leaves, treedef = jax.tree.flatten(tree)
        host = [np.ascontiguousarray(np.asarray(a)[:self.per]) for a in leaves]
        buf = np.concatenate([a.reshape(-1).view(np.uint8) for a in host]) if host else \
            np.zeros(0, np.uint8)
        everyone = np.asarray(multihost_utils.process_allgather(buf))  # [count, bytes]
        out, offset = [], 0
        for a in host:
            parts = []
            for p in range(self.count):
                lo, hi = self.bounds(p)
                raw = everyone[p, offset:offset + a.nbytes]
                parts.append(raw.view(a.dtype).reshape(a.shape)[:hi - lo])
            out.append(jax.numpy.asarray(np.concatenate(parts)))
            offset += a.nbytes
        return jax.tree.unflatten(treedef, out)


def barrier(name: str) -> None:
    """Waits until every process of the run got here (no-op in a one-process run)."""
    if process_count() < 2:
        return
    from jax.experimental import multihost_utils

    multihost_utils.sync_global_devices(name)


def check_same(what: str, *values) -> None:
    """Raises DesyncError unless every process passes the same `values` (host numbers)."""
    if process_count() < 2:
        return
    from jax.experimental import multihost_utils

    blob = json.dumps([np.asarray(v).tolist() for v in values], default=str).encode()
    mine = np.uint32(zlib.crc32(blob))
    every = np.asarray(multihost_utils.process_allgather(np.asarray([mine])))
    if not np.all(every == mine):
        differ = [int(p) for p in np.flatnonzero(every.ravel() != every.ravel()[0])]
        raise DesyncError(f"the processes of this run hold different {what} (process(es)"
                          f" {', '.join(map(str, differ))} differ from process 0): every process"
                          " must run the same command, and a resumed run needs its checkpoint"
                          " files where every process reads the same ones (a shared"
                          " filesystem)")
