"""The project's small error tree.  Vendor errors are wrapped once, at the driver edge."""


class VsdError(Exception):
    """Base of every error vsd raises on purpose."""


class ConfigError(VsdError):
    """A config value is wrong.  The message is one line naming the key (exit code 2)."""

    def __init__(self, key: str, problem: str):
        self.key = key
        self.problem = problem
        super().__init__(f"config error: {key}: {problem}")


class HardwareError(VsdError):
    """A device could not be reached or misbehaved (exit code 1 when it happens at start-up).

    ``terminal``: True when the driver cannot recover from it in this run (e.g. a lost serial bus
    with reconnect disabled); a driver raising one sets it on the instance."""

    terminal: bool = False


class DriverNotFound(VsdError):
    """No driver of that name is registered, or its module (vendor library) cannot be imported."""


class Timeout(HardwareError):
    """A device did not answer within its timeout."""


class SafetyStop(HardwareError):
    """The robot's own safety system stopped it (protective or emergency stop); needs re-enable."""
