"""The MQTT bridge: goals and commands in, state, events and acks out, through one broker.

One aiomqtt client per service (``rover-iba --serve --mqtt mqtt://127.0.0.1:1883 --vehicle-id
rover1``). :meth:`Bridge.handle` is the whole of the incoming side and touches no socket: it
turns a message into an ack, offering what parses to :class:`~rover_iba.serving.Serving`. The
asyncio shell around it (:meth:`Bridge.run`) owns the connection: the last will (``online`` =
``false``, retained), ``online`` = ``true`` on every connect, state at ``state_rate_hz``
(retained), the sensed obstacle points on ``scan`` at up to 2 Hz (QoS 0, rover_iba.mqtt.scan),
events as they happen (QoS 1, kept while the broker is away and sent on reconnect), and
reconnection with exponential backoff. Nothing here can move the rover: the broker going
away changes nothing the control loop reads.

Sessions are clean: goals published while the rover was offline are not delivered later, and a
retained goal or command is refused, so only a live request can move a rover.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import random
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any

import aiomqtt

from rover_iba.clock import Clock
from rover_iba.config import MqttSettings
from rover_iba.errors import ConfigError
from rover_iba.mqtt.connection import BrokerLogin, broker_login, make_client
from rover_iba.mqtt.protocol import (
    VEHICLE_ID,
    CommandRequest,
    RateLimiter,
    Refusal,
    Topics,
    ack_payload,
    event_payload,
    parse_command,
    parse_goal,
    state_payload,
)
from rover_iba.mqtt.scan import ScanSchedule, scan_payload
from rover_iba.service import GoalSpec
from rover_iba.serving import Serving

log = logging.getLogger("rover_iba.mqtt")
PENDING_EVENTS = 1000      # events kept while the broker is away (oldest dropped, counted)
PENDING_ACKS = 1000        # acks waiting for the publisher (a flood's oldest dropped, counted)
INCOMING_QUEUE = 1000      # messages waiting to be handled; beyond it aiomqtt drops (counted)
BACKOFF_MIN_S = 0.5
BACKOFF_MAX_S = 15.0
STABLE_SESSION_S = 30.0    # the backoff starts again from the minimum only after a session this long
SHORT_SESSION_S = 5.0      # sessions this short in a row suggest another client with our id
FLUSH_TIMEOUT_S = 3.0      # at shutdown, for the last events, state and online = false


@dataclass(frozen=True)
class BridgeOptions:
    login: BrokerLogin
    vehicle_id: str
    state_rate_hz: float = 4.0
    keepalive_s: int = 10
    scan_rate_hz: float = 2.0
    goal_burst: int = 3
    goal_rate_per_s: float = 2.0


def bridge_options(settings: MqttSettings, url: str | None, vehicle_id: str | None, insecure: bool,
                   source: str, env: dict[str, str] | None = None) -> BridgeOptions:
    """The bridge's settings, checked: the command line over ``[mqtt]``."""
    vid = vehicle_id or settings.vehicle_id
    if not VEHICLE_ID.match(vid):
        raise ConfigError("--vehicle-id" if vehicle_id else source, "mqtt.vehicle_id",
                          f"expected 1-64 letters, digits, '-' or '_', got {vid!r}")
    login = broker_login(settings, url, insecure, source, env)
    return BridgeOptions(login, vid, settings.state_rate_hz, settings.keepalive_s, settings.scan_rate_hz,
                         settings.goal_burst, settings.goal_rate_per_s)


class _CommandsFirst(asyncio.PriorityQueue[Any]):
    """aiomqtt's incoming queue, with commands (stop, hold) ahead of any goals waiting with
    them; first in, first out otherwise."""

    def __init__(self, maxsize: int = 0) -> None:
        super().__init__(maxsize)
        self._seq = itertools.count()

    def _put(self, item: Any) -> None:
        rank = 0 if str(item.topic.value).endswith("/command") else 1
        super()._put((rank, next(self._seq), item))

    def _get(self) -> Any:
        return super()._get()[2]


class _CountDrops(logging.Filter):
    """Counts aiomqtt's 'queue is full' discards (it only logs them)."""

    def __init__(self, counts: Counter[str]) -> None:
        super().__init__()
        self.counts = counts

    def filter(self, record: logging.LogRecord) -> bool:
        if "queue is full" in record.getMessage():
            self.counts["incoming_dropped"] += 1
        return True


class Bridge:
    def __init__(self, options: BridgeOptions, serving: Serving, clock: Clock) -> None:
        self.options = options
        self.serving = serving
        self.clock = clock
        self.topics = Topics.for_vehicle(options.vehicle_id)
        self.limiter = RateLimiter(options.goal_rate_per_s, options.goal_burst)
        self.scan_schedule = ScanSchedule(options.scan_rate_hz)
        self.counts: Counter[str] = Counter()
        self.refusals: Counter[str] = Counter()
        self.connected = False
        self._events: deque[bytes] = deque()
        self._acks: deque[bytes] = deque()
        self._wake = asyncio.Event()
        self._random = random.Random()
        self._drop_filter = _CountDrops(self.counts)
        serving.svc.listeners.append(self._on_event)

    # --- sans-IO core ---------------------------------------------------------------------------

    def handle(self, topic: str, payload: bytes, retain: bool, now_s: float) -> bytes | None:
        """One incoming message at wall time ``now_s`` (the rate limit is on the broker's side
        of the world, whatever the --speedup): its ack payload, None for a topic not ours."""
        if topic == self.topics.goal:
            self.counts["goals_received"] += 1
            return self._handle_goal(payload, retain, now_s)
        if topic == self.topics.command:
            self.counts["commands_received"] += 1
            return self._handle_command(payload, retain)
        self.counts["ignored"] += 1
        return None

    def _handle_goal(self, payload: bytes, retain: bool, now_s: float) -> bytes:
        if retain:
            return self._refuse(Refusal(None, "retained goal refused: publish goals without the retain flag"))
        req = parse_goal(payload, now_s, self.limiter)
        if isinstance(req, Refusal):
            return self._refuse(req)
        spec = GoalSpec(north_m=req.north_m, east_m=req.east_m, lat_deg=req.lat_deg, lon_deg=req.lon_deg)
        reason = self.serving.offer_goal(req.id, spec)
        return self._refuse(Refusal(req.id, reason)) if reason else self._accept(req.id)

    def _handle_command(self, payload: bytes, retain: bool) -> bytes:
        if retain:
            return self._refuse(Refusal(None, "retained command refused: publish commands without the retain flag"))
        req = parse_command(payload)
        if isinstance(req, Refusal):
            return self._refuse(req)
        assert isinstance(req, CommandRequest)
        reason = self.serving.offer_command(req.command)
        return self._refuse(Refusal(req.id, reason)) if reason else self._accept(req.id)

    def _accept(self, request_id: str | None) -> bytes:
        self.counts["accepted"] += 1
        return ack_payload(request_id, True)

    def _refuse(self, refusal: Refusal) -> bytes:
        self.counts["refused"] += 1
        kind = refusal.reason.split(":")[0][:40]
        self.refusals[kind] += 1
        log.warning("MQTT request %s refused: %s (%d refused so far)", refusal.id, refusal.reason,
                    self.counts["refused"])
        return ack_payload(refusal.id, False, refusal.reason)

    def _on_event(self, event: str, fields: dict[str, Any]) -> None:
        doc = dict(fields)
        payload = event_payload(event, doc.pop("goal_id", None), float(doc.pop("t_s", self.clock.now())), **doc)
        self._keep(self._events, payload, PENDING_EVENTS, "events_dropped")

    def _keep(self, queue: deque[bytes], payload: bytes, limit: int, drop_key: str) -> None:
        if len(queue) >= limit:
            queue.popleft()
            self.counts[drop_key] += 1
        queue.append(payload)
        self._wake.set()

    def state(self) -> bytes:
        return state_payload(self.serving.snapshot())

    def scan(self) -> bytes:
        """The obstacle points the rover senses now (empty without a fresh picture and pose),
        placed with the pose heard when the newest reading arrived: a rover turning at 1 rad/s
        moves a 10 m return 1 m in a tenth of a second, so the latest pose would smear them."""
        svc = self.serving.svc
        now = svc.clock.now()
        pose, age_s = svc.vehicle.pose(now)
        snapshot = svc.vehicle.range_snapshot(now)
        if age_s > svc.config.service.stale_s:
            pose = None
        elif snapshot is not None:
            pose = svc.vehicle.pose_near(snapshot.newest_t_s) or pose
        return scan_payload(now, pose, None if snapshot is None else snapshot.scan)

    # --- the asyncio shell ----------------------------------------------------------------------

    def _client(self) -> aiomqtt.Client:
        o = self.options
        logger = logging.getLogger("rover_iba.mqtt.client")
        if self._drop_filter not in logger.filters:
            logger.addFilter(self._drop_filter)
        return make_client(o.login, f"rover-iba-{o.vehicle_id}", o.keepalive_s,
                           aiomqtt.Will(self.topics.online, b"false", qos=1, retain=True), INCOMING_QUEUE,
                           queue_type=_CommandsFirst)

    async def run(self, done: asyncio.Event) -> None:
        """Stay connected until ``done``: reconnect with backoff; at the end send what is
        pending, the last state and ``online`` = false. Never raises (but CancelledError)."""
        backoff = BACKOFF_MIN_S
        short_in_a_row = 0
        address = self.options.login.address
        while not done.is_set():
            started = time.monotonic()
            try:
                async with self._client() as client:
                    self.connected = True
                    self.counts["connects"] += 1
                    log.info("MQTT: connected to %s as %s", address, self.options.vehicle_id)
                    await self._session(client, done)
                    await asyncio.wait_for(self._flush(client), FLUSH_TIMEOUT_S)
                    await client.publish(self.topics.state, self.state(), qos=1, retain=True)
                    await client.publish(self.topics.online, b"false", qos=1, retain=True)
                    return
            except aiomqtt.MqttError as exc:
                if self.connected:
                    log.warning("MQTT: lost %s (%s); reconnecting", address, exc)
                else:
                    log.warning("MQTT: cannot reach %s (%s); retrying in %.1f s", address, exc, backoff)
            except TimeoutError:
                log.warning("MQTT: %s did not take the last messages in time", address)
            except Exception:  # a bug here must not end the bridge silently, nor reach the rover
                self.counts["errors"] += 1
                log.exception("MQTT: bridge error; reconnecting")
            finally:
                was_connected, self.connected = self.connected, False
            lasted = time.monotonic() - started
            if was_connected and lasted >= STABLE_SESSION_S:
                backoff, short_in_a_row = BACKOFF_MIN_S, 0
            elif was_connected and lasted < SHORT_SESSION_S:
                short_in_a_row += 1
                if short_in_a_row == 3:
                    log.warning("MQTT: the broker keeps dropping us within seconds; is another client using "
                                "the id rover-iba-%s?", self.options.vehicle_id)
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(done.wait(), backoff * self._random.uniform(0.8, 1.2))
            backoff = min(BACKOFF_MAX_S, backoff * 2.0)

    async def _flush(self, client: aiomqtt.Client) -> None:
        """Acks first, then events; each leaves its queue only once the broker has it."""
        t = self.topics
        for queue, topic, key in ((self._acks, t.ack, "acks"), (self._events, t.event, "events")):
            while queue:
                await client.publish(topic, queue[0], qos=1)
                queue.popleft()
                self.counts[key] += 1

    async def _session(self, client: aiomqtt.Client, done: asyncio.Event) -> None:
        t = self.topics
        await client.publish(t.online, b"true", qos=1, retain=True)
        await client.subscribe([(t.goal, 1), (t.command, 1)])
        receiver = asyncio.create_task(self._receive(client), name="mqtt-receive")
        try:
            period_s = 1.0 / self.options.state_rate_hz   # wall time: the broker's load, not the SITL's
            next_state = time.monotonic()
            while not done.is_set():
                if receiver.done():
                    receiver.result()  # re-raises the broker's loss
                    raise aiomqtt.MqttError("the broker's message stream ended")
                await self._flush(client)
                if time.monotonic() >= next_state:
                    await client.publish(t.state, self.state(), qos=0, retain=True)
                    self.counts["states"] += 1
                    next_state = max(next_state + period_s, time.monotonic())
                if self.scan_schedule.due(time.monotonic()):
                    await client.publish(t.scan, self.scan(), qos=0, retain=False)
                    self.counts["scans"] += 1
                self._wake.clear()
                if self._acks or self._events:
                    continue
                wake_at = min(next_state, self.scan_schedule.next_s())
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), min(max(0.0, wake_at - time.monotonic()), 0.1))
        finally:
            receiver.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await receiver

    async def _receive(self, client: aiomqtt.Client) -> None:
        """Handle every message at once and queue its ack: waiting for the broker's PUBACK here
        would let a flood of goals push a later stop out of aiomqtt's queue."""
        async for message in client.messages:
            raw = message.payload
            payload = bytes(raw) if isinstance(raw, bytes | bytearray) else b"" if raw is None else str(raw).encode()
            try:
                ack = self.handle(message.topic.value, payload, bool(message.retain), time.monotonic())
            except Exception:  # never: every input has a refusal; if it happens, say so and go on
                self.counts["errors"] += 1
                log.exception("MQTT: handling a message on %s failed", message.topic.value)
                ack = ack_payload(None, False, "internal error: the request was not applied")
            if ack is not None:
                self._keep(self._acks, ack, PENDING_ACKS, "acks_dropped")
