"""The faults a soak injects, per robot, and their seeded schedule.

A :class:`FaultSpec` says what is done to the system and what the daemon must do about it:
which event (``expect_event``: ``"fault"``, ``"mode"`` or ``"setpoint_rejected"``) and which
mode (``expect_mode``) must be seen on zenoh within ``detect_budget_s + 0.1 s`` of the
injection (``detect_budget_s`` is the detection time the config itself sets, e.g. the target-lost
timeout or the driver's missed-read allowance; 0 where detection should be immediate), whether
the robot must come to rest, how it recovers, and whether the fault may end the run.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

REACTION_S = 0.100  # the bound on fault -> event and mode, beyond the configured detection time


@dataclass(frozen=True)
class FaultSpec:
    name: str
    target: str  # "robot" (the emulator), "camera", "vision" (the vision process) or "zenoh"
    hold_s: float  # how long the fault is applied before it is cleared
    expect_event: str | None  # "fault", "mode", "setpoint_rejected" or None
    expect_mode: str | None  # the mode that must follow, or None: any mode but "fault"
    detect_budget_s: float = 0.0  # detection time the config sets (added to REACTION_S)
    rest: bool = True  # the robot must come to rest
    recovery: str = "enable"  # "enable", "auto" (comes back by itself) or "none"
    may_end_run: bool = False  # the daemon may exit (non-zero) instead of recovering
    args: dict = field(default_factory=dict)

    @property
    def deadline_s(self) -> float:
        return self.detect_budget_s + REACTION_S


def common_faults(cfg) -> list[FaultSpec]:
    """Faults every robot gets: camera stall, target hidden, vision process frozen, floods."""
    lost = float(cfg.control.target_lost_timeout_s)
    # the next frame exposed after the hide, plus its readout delay
    frame_s = 1.0 / float(cfg.camera.fps) + float(cfg.camera.options.get("exposure_delay_s", 0.01))
    return [
        # no frame at all: the last measurement ages past the target-lost timeout
        FaultSpec("camera_stall", "camera", 1.0, "mode", "target_lost", detect_budget_s=lost,
                  recovery="auto"),
        # frames without the target: the next frame says it is not found
        FaultSpec("target_hidden", "camera", 1.0, "mode", "target_lost", detect_budget_s=frame_s,
                  recovery="auto"),
        # SIGSTOP of the vision process: the measurement slot stops being written
        FaultSpec("vision_frozen", "vision", 1.0, "mode", "target_lost", detect_budget_s=lost,
                  recovery="auto"),
        # 2,000 valid setpoints/s with a stop in the middle: the stop must not be lost or late
        FaultSpec("flood_valid_with_stop", "zenoh", 2.0, "mode", "stopped", rest=True,
                  recovery="enable", args={"rate_hz": 2000.0}),
        # 2,000 invalid setpoints/s: each rejected (events), nothing changes, no fault
        FaultSpec("flood_invalid", "zenoh", 2.0, "setpoint_rejected", None, rest=False,
                  recovery="none", args={"rate_hz": 2000.0}),
    ]


def daemon_killed(dead_man_s: float | None) -> FaultSpec:
    """SIGKILL of the daemon: the robot's own dead-man (UR RTDE watchdog, servo Bus Watchdog)
    must stop it, no child process may outlive the daemon, and a new daemon must take over.
    ``dead_man_s`` None: nothing outside the daemon to watch (the simulated robot dies with it)."""
    return FaultSpec("daemon_killed", "daemon", 0.0, None, None, detect_budget_s=dead_man_s or 0.0,
                     rest=dead_man_s is not None, recovery="none", may_end_run=True)


def ur_faults(cfg) -> list[FaultSpec]:
    o = cfg.robot.options
    age = float(o.get("max_state_age_s", 0.1))
    return [
        daemon_killed(1.0 / float(o.get("watchdog_hz", 10.0))),
        FaultSpec("protective_stop", "robot", 0.5, "fault", "fault"),
        FaultSpec("emergency_stop", "robot", 0.5, "fault", "fault"),
        FaultSpec("program_stop", "robot", 0.3, "fault", "fault"),
        FaultSpec("dropped_connection", "robot", 0.5, "fault", "fault", detect_budget_s=age,
                  args={"refuse_s": 0.5}),
        FaultSpec("stall", "robot", 0.4, "fault", "fault", detect_budget_s=age, args={"seconds": 0.4}),
        # data packages 0.2 s late: older than max_state_age_s, so the state is stale
        FaultSpec("latency", "robot", 1.0, "fault", "fault", detect_budget_s=age, args={"seconds": 0.2}),
        FaultSpec("emulator_killed", "robot", 0.5, "fault", "fault", detect_budget_s=age,
                  may_end_run=True),
    ]


def dynamixel_faults(cfg) -> list[FaultSpec]:
    o = cfg.robot.options
    # the driver bridges lost status packets for at most silent_after_ms since the first miss
    bridge_s = float(o.get("silent_after_ms", 50.0)) / 1000.0
    wd_s = float(o.get("bus_watchdog_ms", 100)) / 1000.0
    return [
        daemon_killed(wd_s),
        FaultSpec("overload", "robot", 0.3, "fault", "fault", args={"bits": 32}),
        FaultSpec("overheating", "robot", 0.3, "fault", "fault", args={"bits": 4}),
        FaultSpec("bus_closed", "robot", 0.5, "fault", "fault", may_end_run=True),
        # a trip is seen in the next cycle's read and is a fault (like the UR's RTDE watchdog):
        # mode fault, the unit at rest, motion again only after enable (reenable() clears it)
        FaultSpec("watchdog_trip", "robot", 0.3, "fault", "fault"),
        FaultSpec("servo_silent", "robot", 2.0, "fault", "fault", detect_budget_s=bridge_s,
                  args={"id": 2}),
        FaultSpec("emulator_killed", "robot", 0.5, "fault", "fault", may_end_run=True,
                  args={"watchdog_s": wd_s}),
    ]


def catalogue(robot: str, cfg) -> list[FaultSpec]:
    own = {"ur": ur_faults, "dynamixel": dynamixel_faults}.get(robot)
    return (own(cfg) if own else [daemon_killed(None)]) + common_faults(cfg)


def schedule(faults: list[FaultSpec], seed: int):
    """An endless seeded sequence of (fault, gap before it in s): every fault once in a shuffled
    round, then the next round, so a short soak still sees as many kinds as fit."""
    rng = random.Random(seed)
    while True:
        order = list(faults)
        rng.shuffle(order)
        for f in order:
            yield f, rng.uniform(1.0, 2.5)
