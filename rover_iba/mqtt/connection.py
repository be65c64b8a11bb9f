"""Where the broker is and how to log in: the URL, credentials and TLS, checked before any I/O.

Shared by the rover's bridge and the operator's ``rover-iba-fleet``. Credentials never come
from the command line (process lists and shell history keep it): the username from ``[mqtt]
username`` or ``$ROVER_IBA_MQTT_USERNAME``, the password from ``[mqtt] password_file`` or
``$ROVER_IBA_MQTT_PASSWORD`` (the environment wins). A broker that is not on loopback needs
TLS (``mqtts://``) unless ``--mqtt-insecure`` says otherwise.
"""

from __future__ import annotations

import ipaddress
import logging
import os
import ssl
import urllib.parse
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import aiomqtt

from rover_iba.config import MqttSettings
from rover_iba.errors import ConfigError

ENV_USERNAME = "ROVER_IBA_MQTT_USERNAME"
ENV_PASSWORD = "ROVER_IBA_MQTT_PASSWORD"
TIMEOUT_S = 5.0   # connect, subscribe and QoS 1 publish


@dataclass(frozen=True)
class BrokerAddress:
    tls: bool
    host: str
    port: int

    def __str__(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"


@dataclass(frozen=True)
class BrokerLogin:
    address: BrokerAddress
    username: str | None = None
    password: str | None = field(default=None, repr=False)   # never printed
    ca_file: str = ""
    cert_file: str = ""
    key_file: str = ""
    ssl_context: ssl.SSLContext | None = field(default=None, repr=False, compare=False)  # built once


def is_loopback(host: str) -> bool:
    """Only ``localhost`` and loopback addresses count; other names are not resolved (a name
    that resolves to 127.0.0.1 today may not tomorrow)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_broker_url(url: str, source: str = "--mqtt") -> BrokerAddress:
    """``mqtt://HOST[:PORT]`` (1883) or ``mqtts://HOST[:PORT]`` (8883)."""
    try:
        parts = urllib.parse.urlsplit(url)
        port = parts.port
    except ValueError as exc:
        raise ConfigError(source, "url", f"not a broker URL: {exc}") from None
    if parts.scheme not in ("mqtt", "mqtts"):
        raise ConfigError(source, "url", f"expected mqtt://HOST[:PORT] or mqtts://HOST[:PORT], got {url!r}")
    if parts.username is not None or parts.password is not None:
        raise ConfigError(source, "url", "credentials in the URL are refused: put the username in [mqtt] and "
                          f"the password in a password_file or ${ENV_PASSWORD}")
    if not parts.hostname or parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ConfigError(source, "url", f"expected mqtt://HOST[:PORT] with nothing after it, got {url!r}")
    tls = parts.scheme == "mqtts"
    return BrokerAddress(tls, parts.hostname, port or (8883 if tls else 1883))


def broker_login(settings: MqttSettings, url: str | None, insecure: bool, source: str,
                 env: Mapping[str, str] | None = None) -> BrokerLogin:
    """The command line's URL over ``[mqtt] url``; the environment's credentials over the file's."""
    env = os.environ if env is None else env
    if not (url or settings.url):
        raise ConfigError(source, "mqtt.url", "no broker: give --mqtt URL or [mqtt] url")
    address = parse_broker_url(url or settings.url, "--mqtt" if url else source)
    if not address.tls and not is_loopback(address.host) and not insecure:
        raise ConfigError(source, "mqtt.url", f"{address.host} is not loopback: use mqtts:// (TLS), or "
                          "--mqtt-insecure to send goals and credentials in clear")
    password = env.get(ENV_PASSWORD)
    if password is None and settings.password_file:
        try:
            password = Path(settings.password_file).read_text(encoding="utf-8").rstrip("\r\n")
        except OSError as exc:
            raise ConfigError(source, "mqtt.password_file", f"cannot read: {exc.strerror or exc}") from None
    for key, path in (("ca_file", settings.ca_file), ("cert_file", settings.cert_file),
                      ("key_file", settings.key_file)):
        if path and not Path(path).is_file():
            raise ConfigError(source, f"mqtt.{key}", f"no such file: {path}")
        if path and not address.tls:
            raise ConfigError(source, f"mqtt.{key}", "given, but the URL is not mqtts://")
    if bool(settings.cert_file) != bool(settings.key_file):
        raise ConfigError(source, "mqtt.cert_file", "a client certificate needs both cert_file and key_file")
    login = BrokerLogin(address, env.get(ENV_USERNAME) or settings.username or None, password,
                        settings.ca_file, settings.cert_file, settings.key_file)
    try:  # at start-up, so a bad CA or key is exit 2 now, not a bridge failing later
        return replace(login, ssl_context=tls_context(login))
    except (ssl.SSLError, OSError, ValueError) as exc:
        raise ConfigError(source, "mqtt.ca_file / cert_file / key_file", f"cannot use for TLS: {exc}") from None


def tls_context(login: BrokerLogin) -> ssl.SSLContext | None:
    if not login.address.tls:
        return None
    ctx = ssl.create_default_context(cafile=login.ca_file or None)
    if login.cert_file:
        ctx.load_cert_chain(login.cert_file, login.key_file)
    return ctx


def make_client(login: BrokerLogin, identifier: str, keepalive_s: int = 10, will: aiomqtt.Will | None = None,
                max_queued_incoming: int = 100, queue_type: Any = None) -> aiomqtt.Client:
    """A clean-session MQTT 3.1.1 client: nothing queued for us while we were away is delivered."""
    ctx = login.ssl_context if login.ssl_context is not None else tls_context(login)
    return aiomqtt.Client(
        login.address.host, login.address.port, username=login.username, password=login.password,
        identifier=identifier, clean_session=True, keepalive=keepalive_s, will=will,
        tls_context=ctx, timeout=TIMEOUT_S, max_queued_incoming_messages=max_queued_incoming,
        queue_type=queue_type, logger=logging.getLogger("rover_iba.mqtt.client"))
