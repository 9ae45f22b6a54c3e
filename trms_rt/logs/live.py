"""The live view: a Foxglove WebSocket server (foxglove-sdk) publishing what the log records.

:class:`LiveRecorder` stands where the :class:`~trms_rt.logs.recorder.Recorder` stands: the loop hands
it each record (an append to a bounded queue, the same cost as the log's), it forwards the record
to the log if there is one, and a thread of its own publishes the queue to Foxglove on the log's
topics with the log's JSON schemas, so a live session and a log look the same. The queue drops
the oldest records when it is full, and the SDK drops a slow client's oldest messages: no client
can delay a cycle.

Services (``serve``): ``/trms/status``, ``/trms/stop`` and ``/trms/estop`` always; ``/trms/trials``
and ``/trms/rearm`` only with ``--live-control``. They queue the same requests as ``trms-rt ctl``.
Parameters: the running config, read-only; with ``serve --live-control`` the learning settings
are writable, validated as a config file is and applied from the next batch.
"""

from __future__ import annotations

import collections
import json
import logging
import math
import secrets
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from trms_rt.errors import DuplicateKeyError, reject_duplicate_keys
from trms_rt.logs.live_gate import DEFAULT_ALLOWED_ORIGINS, MAX_CLIENTS, LiveGate
from trms_rt.logs.recorder import SCHEMAS, LoggedCycle, cycle_json

log = logging.getLogger(__name__)

DEFAULT_ADDRESS = ("127.0.0.1", 8765)
LOOPBACK = ("127.0.0.1", "localhost", "::1")
TOPICS = {0: "/trms/cycle", 1: "/trms/trial_summary", 2: "/trms/ilc_feedforward", 3: "/trms/event"}
# a cycle's record arrives ≈ 1 ms after its wake; 4 ms of publishing leaves ≥ 5 ms before the next
PUBLISH_WINDOW_S = 0.004
LOOP_GONE_S = 0.1  # no cycle for this long (between runs, a replay): publish without windows
MAX_REQUEST_BYTES = 1024  # a service request's payload, as a control-socket line
LINGER_S = 0.5  # at stop, the SDK's send threads get this long to deliver the last records


class _SdkLogLines(logging.Handler):
    """The SDK's log lines (one per malformed client message) through this module's logger, ≤ 1 a second."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.limit = RateLimit(1.0)

    def emit(self, record: logging.LogRecord) -> None:
        if self.limit.allow():
            log.warning("live (foxglove-sdk): %s%s", record.getMessage()[:300], self.limit.suppressed())


def _route_sdk_logging() -> None:
    """A client that sends garbage made the SDK write one line per message (4 MB in 18 s): rate-limit them."""
    sdk = logging.getLogger("foxglove")
    if not any(isinstance(h, _SdkLogLines) for h in sdk.handlers):
        sdk.addHandler(_SdkLogLines())
        sdk.propagate = False  # its lines reach the user through trms_rt's handler, limited
        sdk.setLevel(logging.WARNING)  # and its debug records are not even made


def private_loopback_address() -> str:
    """A random address of 127/8 (not 127.0.0.1): Linux answers on all of them, and no page can scan them all."""
    return f"127.{secrets.randbelow(254) + 1}.{secrets.randbelow(256)}.{secrets.randbelow(254) + 1}"


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` → (host, port); ValueError names the form."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or DEFAULT_ADDRESS[0]
    if not port.isdigit() or not 0 <= int(port) <= 65535 or len(text) > 300:
        raise ValueError(f"--live {text[:60]!r}: give [HOST:]PORT, e.g. 127.0.0.1:8765")
    return host, int(port)


class LiveRecorder:
    """A Recorder stand-in that also publishes live; ``recorder`` may be None (live only).

    Parameters
    ----------
    recorder : Recorder or None
    host, port : str, int
        Where the Foxglove server listens (0 = any free port; see :attr:`port`).
    status : callable() -> dict, optional
        Answers ``/trms/status``.
    submit : callable(dict) -> str or None, optional
        Queues a control request (``{"cmd": "estop"}``...) as ``trms-rt ctl`` would; returns an
        error text or None. Without it, no services but status are offered.
    control : bool
        Offer ``/trms/trials`` and ``/trms/rearm`` (anything that can move the rig).
    queue_size : int
        Records held for publishing; the oldest are dropped beyond it.
    parameters : dict, optional
        Flat ``section.key`` → value, offered as Foxglove parameters.
    settable, set_parameters : optional
        The names a client may set, and the callable that validates and queues a change (an
        error text or None); without it every parameter is read-only.
    readonly_hint : str
        Said to a client that tries to set a read-only parameter.
    window_s : float
        The publisher works only this long after each cycle's record arrives, then waits for
        the next: its Python work (and the GIL it holds) stays clear of the loop's next wake.
    period_s : float
        The loop's period (``control.sample_time_s``), s: when the next record is due.
    allowed_origins : iterable of str
        Browser origins whose pages may connect (:mod:`trms_rt.logs.live_gate`); programs that send no
        Origin always may.
    max_clients : int
        Connections at once; beyond, a new one is answered 503.
    """

    def __init__(
        self,
        recorder: Any,
        host: str,
        port: int,
        status: Callable[[], dict[str, Any]] | None = None,
        submit: Callable[[dict[str, Any]], str | None] | None = None,
        control: bool = False,
        queue_size: int = 8192,
        parameters: dict[str, Any] | None = None,
        settable: frozenset[str] = frozenset(),
        set_parameters: Callable[[dict[str, Any]], str | None] | None = None,
        readonly_hint: str = "",
        window_s: float = PUBLISH_WINDOW_S,
        period_s: float = 0.01,
        allowed_origins: Iterable[str] = DEFAULT_ALLOWED_ORIGINS,
        max_clients: int = MAX_CLIENTS,
    ):
        import foxglove

        _route_sdk_logging()
        self.recorder = recorder
        self.q: collections.deque[tuple[int, int, Any]] = collections.deque(maxlen=queue_size)
        self.published = 0
        self._arrival = -math.inf  # when the last cycle's record came (time.monotonic)
        self._period_s = period_s
        self.window_s = window_s
        self._ctx = foxglove.Context()
        self._channels = {
            topic: foxglove.Channel(topic, schema=SCHEMAS[topic], message_encoding="json", context=self._ctx)
            for topic in TOPICS.values()
        }
        services = self._services(status, submit, control)
        caps = [foxglove.Capability.Services] if services else []
        listener: Any = None
        if parameters:
            caps.append(foxglove.Capability.Parameters)
            # the SDK calls every ServerListener method (on_subscribe, ...): inherit its no-op defaults
            listener_class = type("ParametersListener", (_Parameters, foxglove.ServerListener), {})
            listener = listener_class(parameters, settable, set_parameters, readonly_hint)
        # the SDK takes any Origin and Host: it listens where no page can guess (a random address of
        # 127/8, a random port), and the gate on the public address admits the handshakes that may pass
        private = private_loopback_address()
        self.server = foxglove.start_server(
            name="trms-rt",
            host=private,
            port=0,
            services=services,
            capabilities=caps,
            context=self._ctx,
            supported_encodings=["json"],
            server_listener=listener,
        )
        if listener is not None:
            listener.server = self.server
        try:
            self.gate = LiveGate(
                host, port, (private, self.server.port), allowed_origins=allowed_origins, max_clients=max_clients
            )
        except OSError:
            self.server.stop()
            raise
        self.port = self.gate.port
        self.host = host
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, name="trms-live", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ services

    def _services(
        self,
        status: Callable[[], dict[str, Any]] | None,
        submit: Callable[[dict[str, Any]], str | None] | None,
        control: bool,
    ) -> list[Any]:
        import foxglove

        def reply(obj: dict[str, Any]) -> bytes:
            return json.dumps(obj, default=str).encode()

        def request(req: Any) -> dict[str, Any]:
            payload = bytes(req.payload or b"")
            if len(payload) > MAX_REQUEST_BYTES:  # as the control socket: a request is one short object
                raise ValueError(
                    f'the request is {len(payload)} bytes; send at most {MAX_REQUEST_BYTES}, e.g. {{"n": 3}}'
                )
            try:
                body = (
                    json.loads(payload.decode("utf-8") or "{}", object_pairs_hook=reject_duplicate_keys)
                    if payload
                    else {}
                )
            except (UnicodeDecodeError, ValueError, RecursionError) as exc:
                why = str(exc) if isinstance(exc, DuplicateKeyError) else "the request is not JSON"
                raise ValueError(f'{why}; send {{}} or {{"n": 3}}') from None
            if not isinstance(body, dict):
                raise ValueError("the request is not a JSON object")
            return body

        def command(name: str) -> Callable[[Any], bytes]:
            def handle(req: Any) -> bytes:
                msg: dict[str, Any] = {"cmd": name}
                if name == "trials":  # stop and estop act whatever their body: a stop is never refused for its form
                    msg["n"] = request(req).get("n")
                elif name == "rearm":
                    request(req)
                assert submit is not None
                err = submit(msg)
                if err:
                    raise ValueError(err)
                return reply({"ok": True, "queued": name})

            return handle

        out = []
        if status is not None:
            out.append(
                foxglove.Service(
                    name="/trms/status",
                    schema=foxglove.ServiceSchema(name="trms.Status"),
                    handler=lambda req: reply({"ok": True, "status": status()}),
                )
            )
        if submit is not None:  # trials and rearm move the rig: offered only with --live-control
            for name in ("stop", "estop", *(("trials", "rearm") if control else ())):
                out.append(
                    foxglove.Service(
                        name=f"/trms/{name}", schema=foxglove.ServiceSchema(name=f"trms.{name}"), handler=command(name)
                    )
                )
        return out

    # ------------------------------------------------------------------ the Recorder interface

    def cycle(self, log_time_ns: int, values: LoggedCycle) -> None:
        if self.recorder is not None:
            self.recorder.cycle(log_time_ns, values)
        self.q.append((0, log_time_ns, values))
        self._arrival = time.monotonic()  # opens the publisher's next window

    def trial_summary(self, log_time_ns: int, summary: dict[str, Any]) -> None:
        if self.recorder is not None:
            self.recorder.trial_summary(log_time_ns, summary)
        self.q.append((1, log_time_ns, summary))

    def feedforward(self, log_time_ns: int, trial: int, period_s: float, mu: Any) -> None:
        if self.recorder is not None:
            self.recorder.feedforward(log_time_ns, trial, period_s, mu)
        self.q.append(
            (
                2,
                log_time_ns,
                {
                    "trial": trial,
                    "period_s": period_s,
                    "mu_yaw": [float(x) for x in mu[:, 0]],
                    "mu_pitch": [float(x) for x in mu[:, 1]],
                },
            )
        )

    def event(self, log_time_ns: int, name: str, **detail: Any) -> None:
        if self.recorder is not None:
            self.recorder.event(log_time_ns, name, **detail)
        self.q.append((3, log_time_ns, {"event": name, "detail": detail}))

    def message(self, topic: str, log_time_ns: int, obj: dict[str, Any]) -> None:
        """Publish a message as a log holds it (``trms-rt replay``); not forwarded to the log."""
        if topic in self._channels:
            self.q.append((4, log_time_ns, (topic, obj)))

    @property
    def failed(self) -> bool:
        return bool(self.recorder is not None and self.recorder.failed)

    @property
    def error(self) -> str | None:
        return self.recorder.error if self.recorder is not None else None

    def stop(self) -> None:
        """Publish what is queued (for up to 2 s), let the clients receive it, then stop the server.

        The SDK sends from its own threads, and stopping the server drops what they still hold:
        the last records of a run (its trial summary) reached a client only if they were out
        before. ``LINGER_S`` gives them that time; the log is left open.
        """
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(2.0)
            time.sleep(LINGER_S)
            self.gate.close()
            self.server.stop()

    def close(self) -> dict[str, Any]:
        """:meth:`stop`, then close the log."""
        self.stop()
        if self.recorder is not None:
            return dict(self.recorder.close())
        return {"written": 0, "dropped": 0, "error": None}

    # ------------------------------------------------------------------ publishing thread

    def _publish(self) -> None:
        q = self.q
        while not self._stop.is_set() or q:
            since = time.monotonic() - self._arrival
            if since < LOOP_GONE_S and not self._stop.is_set() and (not q or since > self.window_s):
                # a loop is running and this cycle's window is spent (or there is nothing to do): sleep
                # past the next record in one go, never polling, and taking the GIL, near the loop's wake
                time.sleep(max(0.0005, self._period_s - since + 0.0005))
                continue
            if not q:
                time.sleep(0.002)  # no loop running: a replay, or between runs
                continue
            self._publish_one(*q.popleft())

    def _publish_one(self, kind: int, t_ns: int, payload: Any) -> None:
        try:
            if kind == 4:  # a logged message, as it was written
                topic, obj = payload
                self._channels[topic].log(json.dumps(obj, default=str).encode(), log_time=t_ns)
                self.published += 1
                return
            data = (
                cycle_json(t_ns, payload)
                if kind == 0
                else json.dumps(
                    {**payload, "timestamp": {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}}, default=str
                ).encode()
            )
            self._channels[TOPICS[kind]].log(data, log_time=t_ns)
            self.published += 1
        except Exception:  # a bad record must not end the live view
            log.debug("live: could not publish a record", exc_info=True)


class RateLimit:
    """At most one event per ``interval_s``; counts what it held back (for the next line that passes)."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self._next = -math.inf
        self._held = 0

    def allow(self) -> bool:
        now = time.monotonic()
        if now < self._next:
            self._held += 1
            return False
        self._next = now + self.interval_s
        return True

    def suppressed(self) -> str:
        """`` (N like it held back)`` since the last line that passed, or ''; resets the count."""
        held, self._held = self._held, 0
        return f" ({held} like it held back)" if held else ""


def config_parameters(cfg: Any) -> dict[str, Any]:
    """The config's settings as flat ``section.key`` → value (numbers, strings, booleans, lists)."""
    import dataclasses

    out: dict[str, Any] = {}

    def walk(prefix: str, obj: Any) -> None:
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            key = f"{prefix}{f.name}"
            if dataclasses.is_dataclass(v):
                walk(key + ".", v)
            elif isinstance(v, (bool, int, float, str)):
                out[key] = v
            elif isinstance(v, tuple) and all(isinstance(x, (int, float)) for x in v):
                out[key] = [float(x) for x in v]

    walk("", cfg)
    return out


class _Parameters:
    """Foxglove parameters: the running config, readable; ``settable`` ones are written through ``apply``.

    A refused set (read-only, or a value the config schema refuses) is answered with the unchanged
    value, and the reason goes to the clients as a status message and to the log.
    """

    def __init__(
        self,
        values: dict[str, Any],
        settable: frozenset[str] = frozenset(),
        apply: Callable[[dict[str, Any]], str | None] | None = None,
        readonly_hint: str = "",
    ):
        import foxglove

        self._hint = readonly_hint
        self._params = {k: foxglove.Parameter(k, value=v) for k, v in values.items()}
        self._settable = settable if apply is not None else frozenset()
        self._apply = apply
        self._lock = threading.Lock()
        self._log_limit = RateLimit(1.0)
        self.server: Any = None  # set once the server runs: refusals and changes are published to it

    def on_get_parameters(self, client: Any, param_names: list[str], request_id: str | None = None) -> list[Any]:
        with self._lock:
            if not param_names:
                return list(self._params.values())
            return [self._params[n] for n in param_names if n in self._params]

    def on_set_parameters(self, client: Any, parameters: list[Any], request_id: str | None = None) -> list[Any]:
        import foxglove

        out, changed, refused = [], [], []
        with self._lock:
            for p in parameters:
                name = p.name
                if name not in self._params:
                    refused.append(f"{str(name)[:80]}: no such parameter")
                    continue
                if name not in self._settable:
                    refused.append(f"{name} is read-only" + (f" ({self._hint})" if self._hint else ""))
                    out.append(self._params[name])
                    continue
                value = p.get_value()
                assert self._apply is not None
                why = self._apply({name: value})
                if why:
                    refused.append(f"{name}: {why}")
                    out.append(self._params[name])
                    continue
                self._params[name] = foxglove.Parameter(name, value=value)
                out.append(self._params[name])
                changed.append(self._params[name])
        if refused:  # one status a request, however many names it held: the SDK's control queue stays short
            more = f" (and {len(refused) - 3} more)" if len(refused) > 3 else ""
            text = "; ".join(r[:200] for r in refused[:3]) + more
            if self._log_limit.allow():
                log.warning("live: %d parameter(s) not set: %s%s", len(refused), text, self._log_limit.suppressed())
            if self.server is not None:
                self.server.publish_status(f"not set: {text}", foxglove.websocket.StatusLevel.Warning)
        if changed and self.server is not None:
            self.server.publish_parameter_values(changed)  # the other clients see the change too
        return out
