"""The one exception type for input a user got wrong (docs/architecture.md, "Errors")."""


class InputError(ValueError):
    """A flag, file, scenario, bundle or packet is wrong; the message names what and why."""
