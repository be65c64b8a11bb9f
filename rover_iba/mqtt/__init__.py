"""The MQTT side of rover-iba (issue 5): topics and payloads first, sans-IO.

:mod:`rover_iba.mqtt.protocol` turns broker payloads into validated requests or refusals and
the service's state and events into payloads, without touching a socket; the bridge that
connects it to a broker with aiomqtt builds on it.
"""
