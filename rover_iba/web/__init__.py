"""The live fleet map: ``rover-iba-fleet web`` (docs/fleet-map.md).

An asyncio web server (aiohttp) with one MQTT connection as the operator: every rover's state,
scan, events and online flag, checked and bounded (:mod:`~rover_iba.web.sanitize`), kept in a
model (:mod:`~rover_iba.web.model`), pushed to each page over a WebSocket with the latest of
each kind replacing what is still unsent (:mod:`~rover_iba.web.outbox`). Goals and commands
from a page go out through the same validated path as ``rover-iba-fleet goal``
(:mod:`~rover_iba.web.control`, :mod:`rover_iba.mqtt.operator`), and only from a logged-in
session (:mod:`~rover_iba.web.auth`). The page itself (``static/``) is plain JavaScript on a
canvas: no CDN, no framework, no tile server unless the operator names one.
"""
