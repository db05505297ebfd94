"""The zenoh key space (DESIGN.md): everything under ``vsd/<name>/``."""


def state(name: str) -> str:
    return f"vsd/{name}/state"


def events(name: str) -> str:
    return f"vsd/{name}/events"


def status(name: str) -> str:
    return f"vsd/{name}/status"


def setpoint(name: str, field: str = "**") -> str:
    return f"vsd/{name}/setpoint/{field}"


def alive(name: str) -> str:
    return f"vsd/{name}/alive"
