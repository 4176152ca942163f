"""The connection to a running ``shaker daemon``: one JSON line out, one back (docs/api.md).

    from shaker_client import Client
    c = Client()                                   # $SHAKER_SOCKET, else shaker-data/shaker.sock
    c = Client(tcp="127.0.0.1:7878", token_file="operator.token")   # loopback TCP with a token
    print(c.status().manager_state)

Every request of the API is a method of the same name returning the reply as its generated
class (``shaker_client.messages``, from docs/api-schema.json), validated against the schema. A
reply with ``success: false`` raises :class:`~shaker_client.errors.DaemonError` (``Refused``
for a credential or role refusal) whose message is the daemon's.
"""

from __future__ import annotations

import collections
import json
import os
import queue
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Optional, Union

from . import messages as m
from .errors import ConnectionFailed, DaemonError, SchemaError, from_reply

#: The default socket a client uses (the default config's), unless $SHAKER_SOCKET says otherwise.
DEFAULT_SOCKET = "shaker-data/shaker.sock"


def _token(token: Optional[str], token_file: Union[str, os.PathLike, None]) -> Optional[str]:
    """The token to send: ``token``, else the first line of ``token_file``, else $SHAKER_TOKEN
    (as the ``shaker`` CLI does)."""
    if token:
        return token.strip()
    if token_file is not None:
        text = Path(token_file).read_text()
        first = text.splitlines()[0].strip() if text.strip() else ""
        if not first:
            raise ValueError(f"the token file {token_file} is empty")
        return first
    env = os.environ.get("SHAKER_TOKEN", "").strip()
    return env or None


def _parse_tcp(tcp: Union[str, tuple]) -> tuple:
    if isinstance(tcp, tuple):
        return tcp
    host, _, port = str(tcp).rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"tcp address {tcp!r}: expected HOST:PORT, e.g. 127.0.0.1:7878")
    return (host.strip("[]"), int(port))


class _Line:
    """One connection: JSON lines both ways. Lines are split here rather than by a buffered
    file, so a thread blocked reading can be stopped by shutting the socket down, without a
    buffer lock that the interpreter's exit could find held."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.partial = b""
        self.lines: "collections.deque[bytes]" = collections.deque()

    def send(self, obj: dict) -> None:
        data = json.dumps(obj, separators=(",", ":")).encode() + b"\n"
        if len(data) > m.MAX_LINE:
            raise ValueError(
                f"request line of {len(data)} bytes: the daemon takes at most {m.MAX_LINE}"
            )
        self.sock.sendall(data)

    def recv(self, timeout_s: Optional[float] = None) -> Optional[dict]:
        """The next line as JSON; None at end of stream; socket.timeout past ``timeout_s``.
        Replies are not bounded by the request limit (a long history is megabytes)."""
        self.sock.settimeout(timeout_s)
        while not self.lines:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                return None
            parts = (self.partial + chunk).split(b"\n")
            self.partial = parts.pop()
            self.lines.extend(p for p in parts if p.strip())
        line = self.lines.popleft()
        try:
            v = json.loads(line)
        except ValueError as e:
            raise SchemaError(f"not JSON: {line[:200]!r} ({e})") from None
        if not isinstance(v, dict):
            raise SchemaError(f"expected a JSON object, got {line[:200]!r}")
        return v

    def close(self) -> None:
        self.sock.close()


_END = object()


class _Reader:
    """Reads an event stream on a thread of its own, keeping the events of ``kinds`` (all if
    None) in a queue: the socket is drained however slowly the consumer takes them, so the
    daemon never has to drop events for this subscriber while it draws a plot."""

    def __init__(self, conn: _Line, kinds: Optional[set]):
        self.conn = conn
        self.kinds = kinds
        self.queue: "queue.Queue[Any]" = queue.Queue()
        self.thread = threading.Thread(target=self._run, name="shaker-events", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            while True:
                ev = self.conn.recv(None)
                if ev is None:
                    break
                if self.kinds is None or ev.get("event") in self.kinds:
                    self.queue.put(ev)
        except (OSError, ValueError):
            pass
        self.queue.put(_END)

    def get(self, timeout_s: Optional[float]) -> Any:
        return self.queue.get(timeout=timeout_s)

    def close(self) -> None:
        # The shutdown ends the thread's blocking read (it sees the end of the stream).
        try:
            self.conn.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.thread.join(timeout=2)
        self.conn.close()


@dataclass(frozen=True)
class Reconnected:
    """Not a daemon event: :meth:`Client.subscribe` lost its stream (the daemon stopped or
    restarted) and has it again. Events of the gap are not replayed; ask ``status`` or
    ``history_get`` to catch up."""

    down_s: float
    attempts: int
    event: str = "reconnected"


class Client:
    """A client of one daemon, over its unix socket (default) or its loopback TCP listener.

    ``socket``: the socket path (default $SHAKER_SOCKET, else ``shaker-data/shaker.sock``).
    ``tcp``: ``"127.0.0.1:PORT"`` instead; every request then carries the token (``token``, or
    the first line of ``token_file``, or $SHAKER_TOKEN). ``timeout_s`` bounds each reply.
    """

    def __init__(
        self,
        socket: Union[str, os.PathLike, None] = None,
        *,
        tcp: Union[str, tuple, None] = None,
        token: Optional[str] = None,
        token_file: Union[str, os.PathLike, None] = None,
        timeout_s: float = 30.0,
    ):
        if socket is not None and tcp is not None:
            raise ValueError("give a socket path or a tcp address, not both")
        self.tcp = _parse_tcp(tcp) if tcp is not None else None
        self.socket_path = (
            None
            if self.tcp
            else Path(socket or os.environ.get("SHAKER_SOCKET") or DEFAULT_SOCKET)
        )
        self.token = _token(token, token_file)
        self.timeout_s = timeout_s
        self._conn: Optional[_Line] = None
        self._next_id = 1

    # -- the connection ------------------------------------------------------------------

    def where(self) -> str:
        """Where the daemon is looked for, for messages."""
        return f"tcp {self.tcp[0]}:{self.tcp[1]}" if self.tcp else str(self.socket_path)

    def _open(self) -> _Line:
        try:
            if self.tcp:
                s = socket.create_connection(self.tcp, timeout=self.timeout_s)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            else:
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.settimeout(self.timeout_s)
                s.connect(str(self.socket_path))
        except OSError as e:
            hint = "is `[socket] tcp` set?" if self.tcp else "is `shaker daemon` running?"
            raise ConnectionFailed(f"cannot reach the daemon at {self.where()} ({hint}): {e}") from e
        return _Line(s)

    def close(self) -> None:
        """Closes the request connection (a new request opens a new one)."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _line(self, method: str, params: Optional[dict]) -> dict:
        line: dict = {"method": method}
        if params is not None:
            line["params"] = params
        line["id"] = self._next_id
        self._next_id += 1
        if self.token:
            line["token"] = self.token
        return line

    def call(self, method: str, params: Optional[dict] = None) -> dict:
        """Sends one request and returns the daemon's reply as parsed JSON, unchecked against
        the schema; raises :class:`DaemonError` if it says ``success: false``."""
        line = self._line(method, params)
        for attempt in (1, 2):
            fresh = self._conn is None
            if fresh:
                self._conn = self._open()
            conn = self._conn
            try:
                conn.send(line)
            except OSError as e:
                # A daemon that refuses a connection replies and closes at once: read that
                # reply even if the request could not be written. A reused connection the
                # daemon closed (idle) is opened again once.
                if not fresh and attempt == 1:
                    self.close()
                    continue
                reply = self._read_after_failed_write(conn)
                self.close()
                if reply is not None:
                    raise from_reply(reply, method)
                raise ConnectionFailed(f"{self.where()}: {e}") from e
            try:
                reply = self._reply(conn, line["id"])
            except OSError as e:
                self.close()
                raise ConnectionFailed(f"{self.where()}: no reply to `{method}`: {e}") from e
            if reply is None:
                self.close()
                if not fresh and attempt == 1:
                    continue
                raise ConnectionFailed(
                    f"{self.where()}: the daemon closed the connection without replying to "
                    f"`{method}`"
                )
            if "id" not in reply:
                # Not an answer to this request: the daemon closing the connection (idle, or a
                # refusal at connect) says why and closes.
                self.close()
                if str(reply.get("msg", "")).startswith("closing: no request") and attempt == 1:
                    continue
                raise from_reply(reply, method)
            if reply.get("success") is not True:
                raise from_reply(reply, method)
            return reply
        raise ConnectionFailed(f"{self.where()}: `{method}` got no reply")  # pragma: no cover

    @staticmethod
    def _read_after_failed_write(conn: _Line) -> Optional[dict]:
        try:
            return conn.recv(1.0)
        except (OSError, SchemaError):
            return None

    def _reply(self, conn: _Line, want_id: int) -> Optional[dict]:
        while True:
            reply = conn.recv(self.timeout_s)
            if reply is None or reply.get("id") == want_id or "id" not in reply:
                return reply

    def request(self, req: "m.Request") -> Any:
        """Sends a typed request (a ``messages.*Request``) and returns its typed reply."""
        reply = self.call(req.METHOD, req.params_json())
        return m.reply_class(req.METHOD).from_json(reply)

    # -- one method per request ----------------------------------------------------------

    def status(self) -> "m.StatusReply":
        """The queue, the run (trial, progress, recent trials), the live Γ and drive."""
        return self.request(m.StatusRequest())

    def queue_get(self) -> "m.QueueReply":
        """The items waiting in the queue."""
        return self.request(m.QueueGetRequest())

    def queue_item_add(
        self,
        protocol_text: str = "",
        *,
        protocol_path: Optional[str] = None,
        name: Optional[str] = None,
        seed: Optional[int] = None,
        resume: Optional[str] = None,
    ) -> "m.QueuedReply":
        """Queues a protocol given as text. ``protocol_path`` tells the daemon its file name (a
        script is known by its ``.rhai`` name); ``resume=UID`` queues an aborted scan again from
        its trial journal instead."""
        item = m.NewItem(
            protocol_text=protocol_text,
            name=name,
            protocol_path=protocol_path,
            seed=seed,
            resume=resume,
        )
        return self.request(m.QueueItemAddRequest(item=item))

    def submit(
        self, path: Union[str, os.PathLike], *, seed: int = 1, name: Optional[str] = None,
        start: bool = False,
    ) -> "m.QueuedReply":
        """Queues a protocol file as ``shaker submit FILE [--start]`` does (seed 1 unless
        given); ``start`` also starts the queue."""
        p = Path(path)
        queued = self.queue_item_add(
            p.read_text(), protocol_path=str(p.resolve()), name=name, seed=seed
        )
        if start:
            self.queue_start()
        return queued

    def queue_item_remove(self, uid: str) -> "m.RemovedReply":
        return self.request(m.QueueItemRemoveRequest(uid=uid))

    def queue_item_move(self, uid: str, pos: int) -> "m.MovedReply":
        """Moves a queued item to position ``pos`` (0: the head)."""
        return self.request(m.QueueItemMoveRequest(uid=uid, pos=pos))

    def queue_start(self) -> "m.EmptyReply":
        return self.request(m.QueueStartRequest())

    def queue_stop(self) -> "m.EmptyReply":
        """Stops the queue after the running item."""
        return self.request(m.QueueStopRequest())

    def re_pause(self) -> "m.EmptyReply":
        """Pauses the run at its next safe point (between trials)."""
        return self.request(m.RePauseRequest())

    def re_resume(self) -> "m.EmptyReply":
        return self.request(m.ReResumeRequest())

    def re_abort(self, reason: Optional[str] = None) -> "m.EmptyReply":
        """Aborts the run (drive ramped down; the reason is recorded with it)."""
        return self.request(m.ReAbortRequest(reason=reason))

    def estop(self) -> "m.EmptyReply":
        """E-stop: drive to 0 at the next control update, run aborted, queue stopped."""
        return self.request(m.EstopRequest())

    def history_get(self) -> "m.HistoryReply":
        """Finished runs (and attempts), oldest first."""
        return self.request(m.HistoryGetRequest())

    def audit_get(self) -> "m.AuditReply":
        """The audit trail: every state-changing request and every refusal."""
        return self.request(m.AuditGetRequest())

    def inject_fault(self, fault: Union["m.InjectedFault", dict]) -> "m.EmptyReply":
        """Injects a fault into the running run (simulated backend with
        ``safety.allow_fault_injection`` only), e.g. ``{"kind": "accel_gain", "factor": 1.5}``."""
        if isinstance(fault, dict):
            fault = m.InjectedFault.from_json(fault)
        return self.request(m.InjectFaultRequest(fault=fault))

    # -- the event stream ----------------------------------------------------------------

    def subscribe(
        self,
        *,
        reconnect: bool = True,
        retry_for_s: float = 60.0,
        retry_every_s: float = 0.2,
        deadline_s: Optional[float] = None,
        events: Optional[Iterable[str]] = None,
        raw: bool = False,
    ) -> Iterator[Any]:
        """The daemon's events, one ``messages.*Event`` each (``raw``: the parsed JSON).

        ``events``: only these kinds (e.g. ``{"trial_finished", "run_ended"}``); the others are
        dropped as they are read. A thread reads the stream while the caller works on what it
        got (a plot), so the daemon does not drop events for a slow consumer; with ``events``
        the kept ones are all that waits in memory. ``lagged`` (the daemon dropped events for
        this subscriber all the same) always comes through.

        On its own connection. When the stream breaks (the daemon stopped or restarted) and
        ``reconnect`` is set, it connects and subscribes again, trying every ``retry_every_s``
        for up to ``retry_for_s``, and yields a :class:`Reconnected` before the new stream's
        events. The subscription is made when this is called (a refusal raises here), so
        whatever happens after the call is in the stream. ``deadline_s`` (from now) ends the
        iteration with ``TimeoutError``.
        """
        end = None if deadline_s is None else time.monotonic() + deadline_s

        def left() -> Optional[float]:
            if end is None:
                return None
            t = end - time.monotonic()
            if t <= 0:
                raise TimeoutError(f"no event within the deadline ({deadline_s} s)")
            return t

        def subscribed() -> _Line:
            conn = self._open()
            try:
                line = self._line("subscribe", None)
                conn.send(line)
                reply = conn.recv(self.timeout_s)
            except OSError as e:
                conn.close()
                raise ConnectionFailed(f"{self.where()}: subscribe: {e}") from e
            if reply is None:
                conn.close()
                raise ConnectionFailed(f"{self.where()}: closed without answering subscribe")
            if reply.get("success") is not True:
                conn.close()
                raise from_reply(reply, "subscribe")
            m.EmptyReply.from_json(reply)
            return conn

        conn = subscribed()
        kinds = None if events is None else set(events) | {"lagged"}
        return self._stream(conn, subscribed, left, reconnect, retry_for_s, retry_every_s, raw,
                            kinds)

    def _stream(self, conn, subscribed, left, reconnect, retry_for_s, retry_every_s, raw, kinds):
        reader = _Reader(conn, kinds)
        try:
            while True:
                try:
                    ev = reader.get(left())
                except queue.Empty:
                    left()
                    continue
                if ev is not _END:
                    yield ev if raw else m.Event.from_json(ev)
                    continue
                reader.close()
                if not reconnect:
                    return
                lost = time.monotonic()
                attempts = 0
                while True:
                    attempts += 1
                    try:
                        conn = subscribed()
                        break
                    except ConnectionFailed:
                        if time.monotonic() - lost > retry_for_s:
                            raise
                        t = left()
                        time.sleep(min(retry_every_s, t) if t is not None else retry_every_s)
                reader = _Reader(conn, kinds)
                yield Reconnected(down_s=time.monotonic() - lost, attempts=attempts)
        finally:
            reader.close()

    def wait(self, uid: str, *, timeout_s: Optional[float] = None) -> "m.HistoryEntry":
        """Waits until run ``uid`` has ended (completed, aborted or failed; an interrupted
        attempt resumes and is waited past) and returns its last history entry."""

        def ended() -> Optional["m.HistoryEntry"]:
            for e in reversed(self.history_get().items):
                if e.uid == uid and e.outcome != m.RunOutcome.INTERRUPTED:
                    return e
            return None

        events = self.subscribe(deadline_s=timeout_s, events={"run_ended"})
        try:
            # Subscribed first, then checked: a run that ends in between is in the history.
            done = ended()
            if done is not None:
                return done
            for ev in events:
                if isinstance(ev, (Reconnected, m.LaggedEvent)) or (
                    isinstance(ev, m.RunEndedEvent) and ev.uid == uid
                ):
                    done = ended()
                    if done is not None:
                        return done
            raise ConnectionFailed(f"{self.where()}: the event stream ended")
        finally:
            events.close()


def check_reply(method: str, reply: dict) -> Any:
    """Validates a reply of ``method`` against the schema and returns it typed (for replies got
    some other way, e.g. ``shaker status --json``)."""
    if reply.get("success") is not True:
        raise from_reply(reply, method)
    return m.reply_class(method).from_json(reply)


__all__ = ["Client", "Reconnected", "DaemonError", "check_reply", "DEFAULT_SOCKET"]
