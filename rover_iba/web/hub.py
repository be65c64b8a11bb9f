"""The web server's one MQTT connection, as the operator: the broker in, the pages out.

It subscribes to every rover's state, scan, event, online and ack topics, feeds each message to
the :class:`~rover_iba.web.model.FleetModel` and hands the updates to ``deliver`` (the server
fans them out to the pages); acks go to the :class:`~rover_iba.web.control.Control` instead.
Requests from pages are published at QoS 1. The connection is the operator's login (the same
URL, credential and TLS rules as the bridge and ``rover-iba-fleet``), kept up with exponential
backoff; pages are told when the broker comes and goes.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import time
import uuid
from collections.abc import Callable
from typing import Any

import aiomqtt

from rover_iba.mqtt.connection import BrokerLogin, make_client
from rover_iba.mqtt.operator import REQUEST_QOS, Request
from rover_iba.mqtt.protocol import ROOT
from rover_iba.web.model import AckHeard, FleetModel

log = logging.getLogger("rover_iba.web")
KINDS = ("state", "scan", "event", "online", "ack")
INCOMING_QUEUE = 5000
BACKOFF_MIN_S = 0.5
BACKOFF_MAX_S = 15.0


class NotConnected(Exception):
    """No broker connection at the moment: the request was not sent."""


class Hub:
    def __init__(self, login: BrokerLogin, model: FleetModel,
                 deliver: Callable[[list[dict[str, Any]]], None],
                 on_ack: Callable[[AckHeard], None],
                 on_broker: Callable[[bool], None]) -> None:
        self.login = login
        self.model = model
        self.deliver = deliver
        self.on_ack = on_ack
        self.on_broker = on_broker
        self.connected = False
        self.errors = 0
        self._client: aiomqtt.Client | None = None
        self._random = random.Random()

    async def publish(self, request: Request) -> None:
        client = self._client
        if client is None or not self.connected:
            raise NotConnected(f"not connected to the broker {self.login.address}")
        await client.publish(request.topic, request.payload, qos=REQUEST_QOS)

    def handle(self, topic: str, payload: bytes, now_s: float) -> None:
        """One message from the broker. Never raises: a bug is logged and counted."""
        try:
            result = self.model.feed(topic, payload, now_s)
            if isinstance(result, AckHeard):
                self.on_ack(result)
            elif result:
                self.deliver(result)
        except Exception:
            self.errors += 1
            log.exception("fleet map: handling a message on %s failed", topic)

    async def run(self, stop: asyncio.Event) -> None:
        """Stay connected until ``stop``; reconnect with backoff. Never raises (but CancelledError)."""
        backoff = BACKOFF_MIN_S
        while not stop.is_set():
            started = time.monotonic()
            try:
                async with make_client(self.login, f"rover-iba-map-{uuid.uuid4().hex[:8]}",
                                       max_queued_incoming=INCOMING_QUEUE) as client:
                    for kind in KINDS:
                        await client.subscribe(f"{ROOT}/+/{kind}", qos=1)
                    self._client, self.connected = client, True
                    log.info("fleet map: connected to %s", self.login.address)
                    self.on_broker(True)
                    await self._receive(client, stop)
                    return
            except aiomqtt.MqttError as exc:
                log.warning("fleet map: broker %s: %s; retrying in %.1f s", self.login.address, exc, backoff)
            except Exception:
                self.errors += 1
                log.exception("fleet map: MQTT error; reconnecting")
            finally:
                was, self.connected, self._client = self.connected, False, None
                if was:
                    self.on_broker(False)
            if time.monotonic() - started > 30.0:
                backoff = BACKOFF_MIN_S
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), backoff * self._random.uniform(0.8, 1.2))
            backoff = min(BACKOFF_MAX_S, backoff * 2.0)

    async def _receive(self, client: aiomqtt.Client, stop: asyncio.Event) -> None:
        messages = client.messages.__aiter__()
        stopping = asyncio.ensure_future(stop.wait())
        try:
            while not stop.is_set():
                nxt = asyncio.ensure_future(messages.__anext__())
                done, _ = await asyncio.wait({nxt, stopping}, return_when=asyncio.FIRST_COMPLETED)
                if nxt not in done:
                    nxt.cancel()
                    with contextlib.suppress(asyncio.CancelledError, StopAsyncIteration, aiomqtt.MqttError):
                        await nxt
                    return
                try:
                    m = nxt.result()
                except StopAsyncIteration:
                    raise aiomqtt.MqttError("the broker's message stream ended") from None
                self.handle(m.topic.value, _payload_bytes(m.payload), time.time())
        finally:
            stopping.cancel()


def _payload_bytes(raw: Any) -> bytes:
    if isinstance(raw, bytes | bytearray):
        return bytes(raw)
    return b"" if raw is None else str(raw).encode()
