"""Generated targets of a bundle: C99 (float32 or int8) for a flight-controller MCU and a
Lua 5.3 ArduPilot applet, each with the whole decision (encoder, networks, argmax, shield)
and a parity gate against the numpy runtime and the onboard shield (docs/embedded.md)."""
