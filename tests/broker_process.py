"""The test side of MQTT: a broker (sitl.rigs.mqtt_broker) and an operator client that records all it hears.
Tests that check authentication or ACLs are marked ``need_mosquitto``."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import aiomqtt
import pytest

from rover_iba.mqtt.connection import BrokerLogin, make_client
from sitl.rigs.mqtt_broker import MOSQUITTO, ROOT, Broker, run_broker

__all__ = ["ROOT", "Broker", "Operator", "need_mosquitto", "run_broker", "serve_one_goal"]
need_mosquitto = pytest.mark.skipif(MOSQUITTO is None, reason="authentication and ACLs need mosquitto")


def _matches(match: Callable[[Any], bool], doc: Any) -> bool:
    """A state with nulls (no pose yet) or an ack without a field does not match; never an error."""
    try:
        return bool(match(doc))
    except (KeyError, TypeError, AttributeError):
        return False


@dataclass
class Heard:
    topic: str
    doc: Any
    retain: bool
    t: float


class Operator:
    """An MQTT client that records everything under rover-iba/# (or what it is allowed to see)."""

    def __init__(self, login: BrokerLogin, name: str = "test-operator") -> None:
        self.client = make_client(login, f"{name}-{os.urandom(3).hex()}", max_queued_incoming=10_000)
        self.heard: list[Heard] = []
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Operator:
        await self.client.__aenter__()
        await self.client.subscribe("rover-iba/#", qos=1)
        self._task = asyncio.create_task(self._collect())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._task:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, aiomqtt.MqttError):
                await self._task
        with contextlib.suppress(aiomqtt.MqttError):
            await self.client.__aexit__(None, None, None)

    async def _collect(self) -> None:
        async for m in self.client.messages:
            raw = m.payload if isinstance(m.payload, bytes) else b""
            try:
                doc = json.loads(raw)
            except (ValueError, RecursionError):
                doc = raw
            self.heard.append(Heard(m.topic.value, doc, bool(m.retain), time.monotonic()))

    async def send(self, topic: str, payload: bytes | str | dict[str, Any], retain: bool = False) -> None:
        data = json.dumps(payload) if isinstance(payload, dict) else payload
        await self.client.publish(topic, data, qos=1, retain=retain)

    async def wait_for(self, topic: str, match: Callable[[Any], bool] = lambda d: True, timeout_s: float = 10.0,
                       after: float = 0.0) -> Heard:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for h in self.heard:
                if h.topic == topic and h.t >= after and _matches(match, h.doc):
                    return h
            await asyncio.sleep(0.02)
        seen = [(h.topic, h.doc) for h in self.heard if h.topic == topic][-5:]
        raise AssertionError(f"nothing on {topic} matched within {timeout_s} s; last seen: {seen}")

    def on(self, topic: str) -> list[Any]:
        return [h.doc for h in self.heard if h.topic == topic]


async def serve_one_goal(broker: Any, x_m: float, y_m: float, hand_over: Callable[[], None], parked: str) -> None:
    """An operator's one goal to ``rover1`` (``rover-iba --serve``) through ``broker``: wait for the
    service to say it is ready, let the pilot park the rover (``hand_over``, in a thread) until
    its state says mode ``parked``, send the goal, require it accepted and then reached."""
    async with Operator(broker.login("operator")) as op:
        await op.wait_for("rover-iba/rover1/state", lambda d: isinstance(d, dict) and d.get("ready"), 150)
        await asyncio.to_thread(hand_over)    # after its boot, so the autopilot's own start-up has had its say
        await op.wait_for("rover-iba/rover1/state", lambda d: isinstance(d, dict) and d.get("mode") == parked, 30)
        await op.send("rover-iba/rover1/goal", {"id": "g1", "x_m": x_m, "y_m": y_m})
        ack = await op.wait_for("rover-iba/rover1/ack", lambda d: d.get("id") == "g1", 30)
        assert ack.doc["accepted"], ack.doc
        await op.wait_for("rover-iba/rover1/event", lambda d: d.get("event") == "reached", 150)
