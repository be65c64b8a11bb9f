"""The bridge's settings, login and message handling, without a broker."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import pytest

from rover_iba.cli import main as rover_iba_main
from rover_iba.clock import Clock
from rover_iba.config import MqttSettings, load_rover_config
from rover_iba.errors import ConfigError
from rover_iba.mqtt import bridge as bridge_mod
from rover_iba.mqtt.bridge import Bridge, bridge_options
from rover_iba.mqtt.connection import broker_login, parse_broker_url
from rover_iba.service import GoalSpec
from rover_iba.serving import Serving

ROOT = Path(__file__).resolve().parent.parent


def test_broker_urls() -> None:
    assert str(parse_broker_url("mqtt://127.0.0.1")) == "mqtt://127.0.0.1:1883"
    assert str(parse_broker_url("mqtts://broker.example")) == "mqtts://broker.example:8883"
    for bad, why in (("mqtt://u:secret@127.0.0.1", "credentials in the URL are refused"),
                     ("http://127.0.0.1", "expected mqtt://"), ("mqtt://127.0.0.1:1883/x", "nothing after it"),
                     ("mqtt://127.0.0.1:99999", "not a broker URL"), ("mqtt://", "nothing after it")):
        with pytest.raises(ConfigError, match=why) as exc:
            parse_broker_url(bad)
        assert "secret" not in str(exc.value)


def test_login_rules(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not loopback: use mqtts"):
        broker_login(MqttSettings(), "mqtt://10.0.0.5", False, "x", env={})
    assert broker_login(MqttSettings(), "mqtt://10.0.0.5", True, "x", env={}).address.host == "10.0.0.5"
    assert broker_login(MqttSettings(), "mqtts://10.0.0.5", False, "x", env={}).address.tls
    assert broker_login(MqttSettings(), "mqtt://[::1]:1884", False, "x", env={}).address.port == 1884
    with pytest.raises(ConfigError, match="not loopback"):   # a name is never resolved to decide
        broker_login(MqttSettings(), "mqtt://my-broker.local", False, "x", env={})
    pw = tmp_path / "pw"
    pw.write_text("from-file\n")
    s = MqttSettings(username="cfg-user", password_file=str(pw))
    login = broker_login(s, "mqtt://127.0.0.1", False, "x", env={})
    assert (login.username, login.password) == ("cfg-user", "from-file")
    assert "from-file" not in repr(login)
    login = broker_login(s, "mqtt://127.0.0.1", False, "x",
                         env={"ROVER_IBA_MQTT_USERNAME": "env-user", "ROVER_IBA_MQTT_PASSWORD": "from-env"})
    assert (login.username, login.password) == ("env-user", "from-env")
    with pytest.raises(ConfigError, match="password_file: cannot read"):
        broker_login(MqttSettings(password_file=str(tmp_path / "missing")), "mqtt://127.0.0.1", False, "x", env={})
    with pytest.raises(ConfigError, match="is not mqtts"):
        broker_login(MqttSettings(ca_file=str(pw)), "mqtt://127.0.0.1", False, "x", env={})
    with pytest.raises(ConfigError, match="needs both cert_file and key_file"):
        broker_login(MqttSettings(cert_file=str(pw)), "mqtts://127.0.0.1", False, "x", env={})
    junk = tmp_path / "junk.crt"
    junk.write_text("not a certificate")
    with pytest.raises(ConfigError, match="cannot use for TLS"):   # found at start-up, not by the bridge later
        broker_login(MqttSettings(ca_file=str(junk)), "mqtts://127.0.0.1", False, "x", env={})
    with pytest.raises(ConfigError, match="no broker"):
        broker_login(MqttSettings(), None, False, "x", env={})
    with pytest.raises(ConfigError, match="vehicle_id"):
        bridge_options(MqttSettings(), "mqtt://127.0.0.1", "rover/1", False, "x", env={})


def test_mqtt_table_in_the_config(tmp_path: Path) -> None:
    cfg = tmp_path / "r.toml"
    cfg.write_text(f'[sensors]\nlayout = "{ROOT}/configs/sensors/lidar72.toml"\n[mqtt]\nurl = "mqtt://127.0.0.1"\n'
                   'vehicle_id = "r1"\npassword_file = "pw"\ngeofence_polygon = [[0, 0], [10, 0], [0, 10]]\n')
    m = load_rover_config(cfg).mqtt
    assert m.password_file == str(tmp_path / "pw") and m.geofence_polygon == ((0.0, 0.0), (10.0, 0.0), (0.0, 10.0))
    for bad, key in (('geofence_polygon = [[0, 0], [1, 1]]', "geofence_polygon"), ("state_rate_hz = 50", "state_rate"),
                     ('passwd = "x"', "mqtt.passwd"), ("geofence_polygon = [[0, nan], [1, 1], [2, 2]]", "polygon")):
        cfg.write_text(f'[sensors]\nlayout = "{ROOT}/configs/sensors/lidar72.toml"\n[mqtt]\n{bad}\n')
        with pytest.raises(ConfigError, match=key):
            load_rover_config(cfg)


@pytest.mark.parametrize("args, message", [
    (["--serve", "--mqtt", "mqtt://10.1.2.3:1883", "--vehicle-id", "r1"], "not loopback"),
    (["--serve", "--mqtt", "mqtt://r1:hunter2@127.0.0.1", "--vehicle-id", "r1"], "credentials in the URL"),
    (["--serve", "--mqtt", "mqtt://127.0.0.1", "--vehicle-id", "bad/id"], "vehicle_id"),
    (["--goal", "1,2", "--mqtt", "mqtt://127.0.0.1"], "go with --serve"),
])
def test_bad_mqtt_usage_exits_2_before_any_link(args: list[str], message: str,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    assert rover_iba_main(["--connect", "udp:127.0.0.1:9", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "hunter2" not in err


class FakeServing:
    def __init__(self) -> None:
        self.svc = SimpleNamespace(listeners=[])
        self.goals: list[tuple[str, GoalSpec]] = []
        self.commands: list[str] = []
        self.answer: str | None = None

    def offer_goal(self, goal_id: str, spec: GoalSpec) -> str | None:
        self.goals.append((goal_id, spec))
        return self.answer

    def offer_command(self, command: str) -> str | None:
        self.commands.append(command)
        return self.answer

    def snapshot(self) -> dict[str, Any]:
        return {k: None for k in ("t_s", "x_m", "y_m", "lat_deg", "lon_deg", "heading_deg", "speed_mps", "mode",
                                  "armed", "planner", "planner_mode", "goal", "nearest_obstacle_m", "link_ok")}


def _ack(b: Bridge, topic: str, payload: bytes, retain: bool = False) -> dict[str, Any]:
    out = b.handle(topic, payload, retain, 0.0)
    assert out is not None
    return dict(json.loads(out))


def _bridge() -> tuple[Bridge, FakeServing]:
    fake = FakeServing()
    opts = bridge_options(MqttSettings(), "mqtt://127.0.0.1", "rover1", False, "x", env={})
    return Bridge(opts, cast(Serving, fake), Clock()), fake


def test_handle_turns_each_message_into_one_ack_and_offers_only_what_parses() -> None:
    b, fake = _bridge()
    ack = _ack(b, "rover-iba/rover1/goal", b'{"id": "g", "lat_deg": 1.5, "lon_deg": 2.5}')
    assert ack == {"id": "g", "accepted": True}
    assert fake.goals == [("g", GoalSpec(lat_deg=1.5, lon_deg=2.5))]
    fake.answer = "outside the geofence: 900 m"
    ack = _ack(b, "rover-iba/rover1/goal", b'{"id": "h", "x_m": 900, "y_m": 0}')
    assert ack == {"id": "h", "accepted": False, "reason": "outside the geofence: 900 m"}
    n = len(fake.goals)
    for bad in (b"{", b'{"id": "x", "x_m": 1}', b"\x00" * 2000):
        assert _ack(b, "rover-iba/rover1/goal", bad)["accepted"] is False
    retained = _ack(b, "rover-iba/rover1/goal", b'{"id": "r", "x_m": 1, "y_m": 1}', True)
    assert retained["reason"].startswith("retained goal refused")
    assert len(fake.goals) == n, "a refused message reached the service"
    fake.answer = None
    assert _ack(b, "rover-iba/rover1/command", b'{"id": "c", "command": "hold"}')["accepted"]
    assert fake.commands == ["hold"]
    assert b.handle("rover-iba/rover2/goal", b'{"id": "g", "x_m": 1, "y_m": 1}', False, 0.0) is None  # not ours
    assert b.counts["refused"] == 5 and b.counts["accepted"] == 2 and b.counts["ignored"] == 1
    assert sum(b.refusals.values()) == 5


def test_events_are_kept_for_an_outage_within_a_bound() -> None:
    b, fake = _bridge()
    listener = fake.svc.listeners[0]
    for i in range(bridge_mod.PENDING_EVENTS + 5):
        listener("obstacle", {"goal_id": f"g{i}", "t_s": float(i), "side": "left"})
    assert b.counts["events_dropped"] == 5
    kept = [json.loads(e) for e in b._events]
    assert kept[0]["goal_id"] == "g5" and kept[-1]["goal_id"] == f"g{bridge_mod.PENDING_EVENTS + 4}"
    assert json.loads(b.state())["link_ok"] is None
