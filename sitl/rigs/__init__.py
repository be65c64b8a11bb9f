"""Rigs that exercise the simulator and the service: demos, benchmarks, fault injection, fuzzing,
the soak and a test MQTT broker. Nothing in ``sitl`` itself imports from here."""
