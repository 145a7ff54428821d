"""The processes of a multi-machine run: who they are, how they meet, how host data crosses between them.

A run of ``N`` experiments on ``P`` processes (one or more per machine) gives process ``k`` the
contiguous experiments :func:`experiment_range` ``(N, k, P)``; each runs its own as an ordinary
local run on its own devices. Experiment ``i`` draws only from ``fold_in(PRNGKey(seed), i)`` and
its numbers do not depend on the lanes beside it, so the processes' rows put end to end are the
rows of one process running all ``N``. They exchange host-side numpy data only, at the points
the caller chooses (:func:`gather`, :func:`gather_rows`, :func:`broadcast`), never inside a
compiled program.

**Starting.** Process 0 hosts JAX's coordinator on ``HOST:PORT``. ``jax.distributed.initialize``
aborts the whole process (SIGABRT, no exception) when its coordinator does not answer in time, so
:func:`initialize` first holds a rendezvous of its own on that port (:func:`rendezvous`): process 0
listens there; every process, process 0 included (which checks that ``HOST`` names its own
machine), connects and says which process it is, how many there are and the settings it runs;
when all ``P`` have come with the same settings, process 0 answers each "go", closes its listener
and every process calls ``jax.distributed.initialize``, whose coordinator then binds the same
port. A coordinator that does not answer, a port in use, a process id given twice, processes
started with other settings or a process that does not come within the timeout end the
rendezvous with a :class:`ClusterError` in words, on every process that got that far.

**After the start.** Should a process die later, the others fail too: a collective with it fails
at once, and JAX's coordination service ends every process once the dead one has missed its
heartbeats (``heartbeat_timeout_seconds``, 100 s by default).

CPU processes exchange data through JAX's CPU collectives (``jax_cpu_collectives_implementation``,
``"gloo"`` by default); :func:`initialize` selects gloo when they are off.
"""
from __future__ import annotations

import io
import json
import math
import secrets
import selectors
import socket
import time
from typing import Any, List, NamedTuple, Optional

import numpy as np

from hrljax.precision import HOST_COUNT


class ClusterError(RuntimeError):
    """The processes of a run could not start together: the message says why and what to check."""


class Address(NamedTuple):
    """The coordinator's ``host`` and ``port``."""

    host: str
    port: int

    def __str__(self) -> str:
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"


def parse_address(text: str) -> Address:
    """``"HOST:PORT"`` (or ``"[IPv6]:PORT"``) as an :class:`Address`; a ``ValueError`` in words otherwise."""
    host, sep, port = text.strip().rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    if not sep or not host or ":" in host and not text.strip().startswith("["):
        raise ValueError(f"{text!r} is not HOST:PORT (e.g. node001:12345 or [::1]:12345)")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: the port must be a number in 1..65535")
    return Address(host, int(port))


def experiment_range(n: int, k: int, p: int) -> tuple:
    """``(first, count)``: the experiments ``first .. first + count - 1`` (of ``0 .. n - 1``) of
    process ``k`` of ``p``, contiguous and in process order; the first ``n mod p`` processes get
    ``ceil(n / p)``, the others ``floor(n / p)``."""
    if p < 1 or not 0 <= k < p:
        raise ValueError(f"process {k} of {p}: need 0 <= process < processes")
    if n < p:
        raise ValueError(f"{n} experiments cannot be shared by {p} processes (each needs at least one)")
    q, r = divmod(n, p)
    return k * q + min(k, r), q + (1 if k < r else 0)


# ------------------------------------------------------------------------------------- rendezvous

_POLL_S = 0.2


def _send(sock: socket.socket, message: dict) -> None:
    sock.sendall((json.dumps(message) + "\n").encode())


def _listen(port: int) -> socket.socket:
    """A listening socket on every interface of this machine (as JAX's coordinator binds), non-blocking."""
    try:
        if socket.has_dualstack_ipv6():
            server = socket.create_server(("", port), family=socket.AF_INET6, dualstack_ipv6=True)
        else:
            server = socket.create_server(("", port))
    except OSError as err:
        raise ClusterError(f"process 0 cannot listen on port {port} ({err.strerror or err}); it hosts the "
                           "coordinator there: choose a free port") from None
    server.setblocking(False)
    return server


def _connect(address: Address, deadline: float, process_id: int, timeout: float) -> socket.socket:
    """A connection to the coordinator's address, retried until ``deadline``."""
    last = None
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            return socket.create_connection((address.host, address.port), timeout=max(min(left, 5.0), 0.05))
        except socket.gaierror as err:
            raise ClusterError(f"process {process_id}: the coordinator's host {address.host!r} is unknown "
                               f"({err.strerror or err})") from None
        except OSError as err:
            last = err
            time.sleep(min(_POLL_S, max(deadline - time.monotonic(), 0)))
    why = f" ({last.strerror or last})" if last is not None else ""
    raise ClusterError(f"process {process_id}: the coordinator {address} did not answer within {timeout:g} s{why}; "
                       "start process 0 there (it hosts the coordinator) or check --coordinator")


class _Line:
    """Newline-terminated JSON messages read from a socket, without blocking."""

    def __init__(self, sock: socket.socket):
        self.sock, self.buf = sock, b""

    def read(self) -> Optional[Any]:
        """The next message, ``None`` while incomplete; ``EOFError`` when the peer closed first."""
        if b"\n" not in self.buf:
            data = self.sock.recv(65536)
            if not data:
                raise EOFError
            self.buf += data
        if b"\n" not in self.buf:
            return None
        line, self.buf = self.buf.split(b"\n", 1)
        try:
            return json.loads(line)
        except ValueError:
            return {"garbled": line[:80].decode(errors="replace")}


def _differences(a: Any, b: Any, k: int) -> str:
    """What differs between process 0's settings ``a`` and process ``k``'s ``b``."""
    if isinstance(a, dict) and isinstance(b, dict):
        keys = sorted(set(a) | set(b))
        return "; ".join(f"{n}: process 0 {a.get(n)!r}, process {k} {b.get(n)!r}" for n in keys if a.get(n) != b.get(n))
    return f"process 0 {a!r}, process {k} {b!r}"


def _admitted(hello: Any, joined: dict, num_processes: int, token: str, settings: Any, address: Address) -> int:
    """The process id of ``hello``, a process's first message to process 0, if it may join the
    run (``joined``: the ids so far); else a :class:`ClusterError` saying why not."""
    k = hello.get("process_id") if isinstance(hello, dict) else None
    if not isinstance(k, int) or "num_processes" not in hello:
        raise ClusterError(f"something that is not an hrljax process connected to the coordinator {address}; "
                           "choose another port")
    if hello["num_processes"] != num_processes:
        raise ClusterError(f"process {k} was started with --num-processes {hello['num_processes']}, process 0 with "
                           f"{num_processes}")
    if not 0 <= k < num_processes:
        raise ClusterError(f"a process was started with --process-id {k}, not in 0..{num_processes - 1}")
    if k in joined or (k == 0 and hello.get("token") != token):
        raise ClusterError(f"two processes were started with --process-id {k}")
    if json.loads(json.dumps(hello.get("settings"))) != json.loads(json.dumps(settings)):
        differences = _differences(settings, hello.get("settings"), k)
        raise ClusterError(f"process {k} runs other settings than process 0 ({differences}); start every process "
                           "with the same arguments")
    return k


def _host(address: Address, num_processes: int, settings: Any, deadline: float, timeout: float) -> None:
    """Process 0's side of :func:`rendezvous`."""
    server = _listen(address.port)
    token = secrets.token_hex(8)
    sel = selectors.DefaultSelector()
    sel.register(server, selectors.EVENT_READ)
    peers: dict = {}  # socket -> its _Line
    own = None
    try:
        try:
            own = _connect(address, deadline, 0, timeout)
        except ClusterError:
            raise ClusterError(f"process 0 cannot reach its own coordinator at {address}; HOST must name the "
                               "machine of process 0") from None
        _send(own, {"process_id": 0, "num_processes": num_processes, "token": token, "settings": settings})
        joined: dict = {}  # process id -> socket
        while len(joined) < num_processes:
            if time.monotonic() >= deadline:
                missing = [k for k in range(num_processes) if k not in joined]
                if 0 in missing:
                    raise ClusterError(f"process 0 reached something else than itself at {address}; HOST must name "
                                       "the machine of process 0")
                raise ClusterError(f"processes {', '.join(map(str, missing))} of {num_processes} did not reach the "
                                   f"coordinator {address} within {timeout:g} s")
            for key, _ in sel.select(timeout=_POLL_S):
                if key.fileobj is server:
                    try:
                        conn, _ = server.accept()
                    except BlockingIOError:
                        continue
                    conn.setblocking(False)
                    peers[conn] = _Line(conn)
                    sel.register(conn, selectors.EVENT_READ)
                    continue
                conn = key.fileobj
                try:
                    hello = peers[conn].read()
                except BlockingIOError:
                    continue
                except (EOFError, ConnectionError):  # it gave up before "go": forget it
                    sel.unregister(conn)
                    peers.pop(conn).sock.close()
                    joined = {k: s for k, s in joined.items() if s is not conn}
                    continue
                if hello is None:
                    continue
                joined[_admitted(hello, joined, num_processes, token, settings, address)] = conn
        for conn in joined.values():
            conn.setblocking(True)
            _send(conn, {"go": True})
        own.close()  # the clients close first: no connection on the coordinator's port lingers in TIME_WAIT
        own = None
        for conn in joined.values():
            conn.settimeout(max(deadline - time.monotonic(), 1.0))
            try:
                while conn.recv(65536):
                    pass
            except OSError:
                pass
    except ClusterError as err:
        for conn in peers:
            try:
                conn.setblocking(True)
                _send(conn, {"error": str(err)})
            except OSError:
                pass
        raise
    finally:
        if own is not None:
            own.close()
        for conn in peers:
            conn.close()
        sel.close()
        server.close()


def _join(address: Address, process_id: int, num_processes: int, settings: Any, deadline: float,
          timeout: float) -> None:
    """The side of :func:`rendezvous` of every process but 0."""
    sock = _connect(address, deadline, process_id, timeout)
    try:
        _send(sock, {"process_id": process_id, "num_processes": num_processes, "settings": settings})
        reader = _Line(sock)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise ClusterError(f"process {process_id}: the coordinator {address} answered, but not every process "
                                   f"joined within {timeout:g} s")
            sock.settimeout(left)
            try:
                reply = reader.read()
            except socket.timeout:
                continue
            except (EOFError, ConnectionError):
                raise ClusterError(f"process {process_id}: the coordinator {address} closed the connection before "
                                   "the run could start (is it an hrljax process 0?)") from None
            if reply is None:
                continue
            if isinstance(reply, dict) and reply.get("go"):
                return
            if isinstance(reply, dict) and "error" in reply:
                raise ClusterError(f"process {process_id}: {reply['error']}")
            raise ClusterError(f"process {process_id}: {address} is not an hrljax coordinator; check --coordinator")
    finally:
        sock.close()


def rendezvous(address: Address, process_id: int, num_processes: int, timeout: float, settings: Any = None) -> None:
    """Meet the other processes on ``address`` before JAX does (see the module docstring): returns
    once all ``num_processes`` have come with the same ``settings`` (any JSON value), raises
    :class:`ClusterError` otherwise, at the latest ``timeout`` seconds after the call."""
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(f"process {process_id} of {num_processes}: need 0 <= process id < processes")
    if not timeout > 0:
        raise ValueError(f"timeout must be > 0 seconds, got {timeout}")
    deadline = time.monotonic() + timeout
    if process_id == 0:
        _host(address, num_processes, settings, deadline, timeout)
    else:
        _join(address, process_id, num_processes, settings, deadline, timeout)


def initialize(address: Address, process_id: int, num_processes: int, timeout: float = 60.0,
               settings: Any = None) -> None:
    """Start this process of a multi-process run: :func:`rendezvous`, then
    ``jax.distributed.initialize`` (CPU collectives through gloo unless another implementation is
    chosen). Call before any JAX computation."""
    import jax

    rendezvous(address, process_id, num_processes, timeout, settings)
    if jax.config.jax_cpu_collectives_implementation in (None, "", "none"):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=str(address), num_processes=num_processes, process_id=process_id,
                               initialization_timeout=max(int(math.ceil(timeout)), 1))


def process_id() -> int:
    """This process's index in the run (0 for a single-process run)."""
    import jax

    return jax.process_index()


def process_count() -> int:
    """The number of processes in the run (1 for a single-process run)."""
    import jax

    return jax.process_count()


# ------------------------------------------------------------------------------ host data exchange

_MAX_BYTES = 2**31 - 1


def _capacity(size: int) -> int:
    """The buffer length carrying ``size`` bytes: a power of two, so that the exchanges of a run
    reuse a few compiled programs instead of compiling one per size."""
    return 1 << max(int(size) - 1, 0).bit_length()


def _allgather_bytes(payload: bytes) -> List[bytes]:
    """Every process's ``payload``, in process order (carried as ``uint8``: no dtype is narrowed)."""
    if process_count() == 1:
        return [payload]
    from jax.experimental import multihost_utils

    if len(payload) > _MAX_BYTES:
        raise ValueError(f"cannot exchange {len(payload)} bytes at once between processes (at most {_MAX_BYTES})")
    sizes = np.asarray(multihost_utils.process_allgather(np.asarray([len(payload)], HOST_COUNT))).reshape(-1)
    buf = np.zeros(_capacity(int(sizes.max())), np.uint8)
    buf[:len(payload)] = np.frombuffer(payload, np.uint8)
    parts = np.asarray(multihost_utils.process_allgather(buf))
    return [parts[i, :int(n)].tobytes() for i, n in enumerate(sizes)]


def _host_leaves(tree) -> tuple:
    """``(numpy leaves, treedef)``; PRNG key arrays become their key data."""
    import jax

    leaves, treedef = jax.tree_util.tree_flatten(tree)
    out = []
    for leaf in leaves:
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        out.append(np.asarray(leaf))
    return out, treedef


def _pack(arrays: dict) -> bytes:
    """``{name: numpy array}`` as the bytes of an ``.npz`` (no pickle); nothing for no arrays."""
    if not arrays:
        return b""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _unpack(payload: bytes) -> dict:
    if not payload:
        return {}
    with np.load(io.BytesIO(payload), allow_pickle=False) as z:
        return {name: z[name] for name in z.files}


def _as_tree(arrays: dict, treedef):
    import jax

    if len(arrays) != treedef.num_leaves:
        raise ValueError(f"another process sent {len(arrays)} leaves, this one expects {treedef.num_leaves}: the "
                         "processes run different programs")
    return jax.tree_util.tree_unflatten(treedef, [arrays[f"leaf{i}"] for i in range(len(arrays))])


def _named(leaves: list) -> dict:
    return {f"leaf{i}": a for i, a in enumerate(leaves)}


def gather_named(arrays: dict) -> list:
    """Every process's ``{name: numpy array}`` in process order, on every process (the names and
    shapes may differ between processes)."""
    return [_unpack(p) for p in _allgather_bytes(_pack({k: np.asarray(v) for k, v in arrays.items()}))]


def gather(tree) -> list:
    """Every process's ``tree`` (numpy leaves, PRNG keys as key data), in process order, on every
    process. Each process passes a tree of the same structure; shapes and sizes may differ."""
    leaves, treedef = _host_leaves(tree)
    return [_as_tree(a, treedef) for a in gather_named(_named(leaves))]


def concat_rows(trees: list):
    """The trees of :func:`gather` put end to end along the leading axis of every leaf."""
    import jax

    return jax.tree_util.tree_map(lambda *parts: np.concatenate(parts, axis=0), *trees)


def gather_rows(tree):
    """``tree`` of every process (rows: each leaf's leading axis, e.g. one per experiment; the
    counts may differ), concatenated in process order, on every process."""
    return concat_rows(gather(tree))


def _broadcast_bytes(payload: bytes) -> bytes:
    """Process 0's ``payload`` on every process (the others' is ignored)."""
    if process_count() == 1:
        return payload
    from jax.experimental import multihost_utils

    if len(payload) > _MAX_BYTES:
        raise ValueError(f"cannot send {len(payload)} bytes at once to the other processes (at most {_MAX_BYTES})")
    size = int(np.asarray(multihost_utils.broadcast_one_to_all(np.asarray([len(payload)], HOST_COUNT))).reshape(-1)[0])
    buf = np.zeros(_capacity(size), np.uint8)
    if process_id() == 0:
        buf[:size] = np.frombuffer(payload, np.uint8)
    return np.asarray(multihost_utils.broadcast_one_to_all(buf)).astype(np.uint8)[:size].tobytes()


def broadcast(tree):
    """Process 0's ``tree`` (numpy leaves, PRNG keys as key data) on every process; the others
    pass a tree of the same structure (any shapes: only its structure is used)."""
    leaves, treedef = _host_leaves(tree)
    return _as_tree(_unpack(_broadcast_bytes(_pack(_named(leaves)) if process_id() == 0 else b"")), treedef)


def broadcast_json(value: Any = None) -> Any:
    """Process 0's JSON ``value`` on every process (the others' ``value`` is ignored)."""
    return json.loads(_broadcast_bytes(json.dumps(value).encode() if process_id() == 0 else b""))
