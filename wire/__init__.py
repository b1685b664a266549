"""The MAVLink contract of docs/mavlink.md in code: pymavlink (and mission) only.

``ids`` (system/component ids, ArduCopter modes, type masks, link directions, command
states), ``taskboard`` (the NAMED_VALUE_INT task progress, both ways), ``signing`` (key
loading, the signing clock, the verify-then-record check), ``framing`` (datagram ->
verified frames, every drop counted by reason), ``address`` (the one grammar of link
addresses, free ports). Nothing is imported here, so each user loads only what it needs.
"""
