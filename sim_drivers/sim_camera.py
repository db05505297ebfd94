"""Interface-level simulated camera: renders the target from the robot's current pose.

Timing model: frames are exposed on a fixed grid of 1/fps; frame k is exposed at
``t_k = t0 + k / fps`` using the camera pose at that instant (read from ``pose_source``), and
becomes available ``exposure_delay_s`` later (readout + transfer).  ``Frame.stamp_ns`` is the
exposure time, so a consumer sees the true capture-to-use latency.  Noise is seeded per frame
(``seed + seq``), so a run is reproducible.  Occlusion windows ``hide_target``
(``[[start, end], ...]``, seconds since the control loop started -- so they are the same
whatever the start-up took; never before it) hide the target, to test loss and recovery.

Run-time faults (fault-injection soaks): with ``control_port`` (option, 0 = off) the camera
listens for JSON datagrams on 127.0.0.1:PORT, read without blocking at each ``read()``:
``{"cmd": "hide", "seconds": S}`` (target not rendered for S s), ``{"cmd": "show"}``,
``{"cmd": "stall", "seconds": S}`` (no frame delivered for S s, as a stuck camera).  Each is
answered ``{"ok": true, "cmd": ..., "t_ns": <CLOCK_MONOTONIC when taken>}`` (or ``ok: false``
and ``error``).  A datagram is taken at the camera's next ``read()`` (at most one frame period).
"""

from __future__ import annotations

import json
import socket

import numpy as np

from vsd.config_reader import Section, check_array
from vsd.errors import ConfigError, HardwareError, Timeout
from vsd.geometry.se3 import inv
from vsd.interfaces import CameraInfo, Frame
from vsd.sim_drivers.render import PlanarTexture, RenderOptions, dots_texture, render_planar
from vsd.sim_drivers.world import SimWorld


def target_render_texture(target, seed: int = 0) -> PlanarTexture:
    """The printed target as the renderer needs it, for every ``target.kind``.

    "dots" uses the renderer's dot pattern (its first dot is larger, so the dot tracker can
    order the points); "texture" and "aruco" come from :mod:`vsd.sim_drivers.textures`, the same
    textures the trackers build their templates from.
    """
    if target.kind == "dots":
        return dots_texture(target.points, target.dot_radius_m, target.size_m)
    from vsd.sim_drivers.textures import target_texture

    try:
        tex = target_texture(target.kind, target.points, target.size_m, target.dot_radius_m, seed=seed,
                             dictionary=target.dictionary, marker_id=target.marker_id)
    except ValueError as exc:
        raise ConfigError("target.points", str(exc)) from None
    return PlanarTexture(tex.image, tex.px_per_m[0])


class SimCamera:
    def __init__(self, info: CameraInfo, texture, world: SimWorld, e_T_c: np.ndarray, clock,
                 pose_source, opts: RenderOptions, exposure_delay_s: float, hide_windows: np.ndarray,
                 t0_ns: int, seed: int, lighting_wave: float = 0.0, lighting_period_s: float = 5.0,
                 control_start_s=None):
        self.info = info
        self._texture = texture
        self._world = world
        self._e_T_c = e_T_c
        self._clock = clock
        self._pose_source = pose_source
        self._opts = opts
        self._delay_ns = int(exposure_delay_s * 1e9)
        self._period_ns = int(round(1e9 / info.fps))
        self._hide = hide_windows
        self._t0_ns = t0_ns
        self._seed = seed
        self._wave = lighting_wave
        self._wave_period_s = lighting_period_s
        self._control_start_s = control_start_s or (lambda: 0.0)
        self._next_seq = 0
        self._open = False
        self._last: Frame | None = None
        self.control_port = 0  # set by from_config; opened in open()
        self._ctl_sock: socket.socket | None = None
        self._hide_until_ns = 0
        self._stall_until_ns = 0
        self._b_T_e = np.eye(4)  # the tool pose of the last exposure (set by _camera_pose)

    @classmethod
    def from_config(cls, options: dict, context) -> "SimCamera":
        cfg = context.config
        s = Section(options, context.section)
        opts = RenderOptions(
            background=s.int("background", 70, lo=0, hi=255),
            noise_sigma=s.float("noise_sigma", 2.0, lo=0.0, hi=100.0),
            blur_sigma_px=s.float("blur_sigma_px", 0.7, lo=0.0, hi=20.0),
            gain=s.float("gain", 1.0, lo=0.0, hi=10.0),
            bias=s.float("bias", 0.0, lo=-255.0, hi=255.0),
        )
        delay = s.float("exposure_delay_s", 0.01, lo=0.0, hi=1.0)
        hide = s.raw("hide_target", [])
        hide = np.zeros((0, 2)) if hide == [] else check_array(hide, s.key("hide_target"), (None, 2), lo=0.0)
        wave = s.float("lighting_wave", 0.0, lo=0.0, hi=0.9)
        wave_period = s.float("lighting_period_s", 5.0, lo=0.01, hi=1e6)
        control_port = s.int("control_port", 0, lo=0, hi=65535)
        s.finish()
        if context.pose_source is None:
            raise ConfigError("camera.driver", "the simulated camera needs a simulated or emulated robot pose")
        # The printed target is the same whatever the noise seed: trackers that build their
        # template from the config (vision.options.texture_seed, default 0) must see this one.
        texture = target_render_texture(cfg.target, seed=0)
        c = cfg.camera
        info = CameraInfo(width=c.width, height=c.height, fps=c.fps, K=c.K, dist=c.dist)
        clock = context.extras["clock"]
        t0_ns = context.extras.get("t0_ns", clock.now_ns())
        cam = cls(info, texture, SimWorld.from_config(cfg), cfg.robot.e_T_c, clock,
                  context.pose_source, opts, delay, hide, t0_ns, cfg.sim.seed, wave, wave_period,
                  context.extras.get("control_start_s"))
        cam.control_port = control_port
        return cam

    def open(self) -> None:
        if self.control_port and self._ctl_sock is None:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind(("127.0.0.1", self.control_port))
            except OSError as exc:
                sock.close()
                raise HardwareError(f"sim camera: control_port {self.control_port}: "
                                    f"{exc.strerror or exc}") from None
            sock.setblocking(False)
            self._ctl_sock = sock
        self._open = True
        now = self._clock.now_ns()
        self._next_seq = max(0, (now - self._t0_ns) // self._period_ns + 1)

    def close(self) -> None:
        self._open = False
        if self._ctl_sock is not None:
            self._ctl_sock.close()
            self._ctl_sock = None

    def _poll_control(self) -> None:
        """Take the pending control datagrams (never blocks)."""
        while self._ctl_sock is not None:
            try:
                data, peer = self._ctl_sock.recvfrom(2048)
            except OSError:  # BlockingIOError: nothing pending
                return
            now = self._clock.now_ns()
            try:
                req = json.loads(data)
                cmd = req["cmd"]
                seconds = float(req.get("seconds", 0.0))
                if not 0.0 <= seconds <= 3600.0:
                    raise ValueError(f"seconds must be in [0, 3600], got {seconds}")
                if cmd == "hide":
                    self._hide_until_ns = now + int(seconds * 1e9)
                elif cmd == "show":
                    self._hide_until_ns = 0
                elif cmd == "stall":
                    self._stall_until_ns = now + int(seconds * 1e9)
                else:
                    raise ValueError(f"unknown cmd {cmd!r} (hide, show, stall)")
                reply = {"ok": True, "cmd": cmd, "t_ns": now}
            except (ValueError, KeyError, TypeError) as exc:
                reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            try:
                self._ctl_sock.sendto(json.dumps(reply).encode(), peer)
            except OSError:
                pass

    def _exposure_ns(self, seq: int) -> int:
        return self._t0_ns + seq * self._period_ns

    def read(self, timeout_s: float) -> Frame:
        if not self._open:
            raise HardwareError("sim camera: read before open()")
        self._poll_control()
        if self._stall_until_ns:
            now = self._clock.now_ns()
            if now < self._stall_until_ns:
                if self._stall_until_ns - now > timeout_s * 1e9:
                    self._clock.sleep_until(now + int(timeout_s * 1e9))
                    raise Timeout(f"sim camera: no frame within {timeout_s:g} s (stalled)")
                self._clock.sleep_until(self._stall_until_ns)
                # the next frame is the first one exposed after the stall
                self._next_seq = max(self._next_seq, -(-(self._stall_until_ns - self._t0_ns) // self._period_ns))
            self._stall_until_ns = 0
        seq = self._next_seq
        t_exp = self._exposure_ns(seq)
        if t_exp + self._delay_ns - self._clock.now_ns() > timeout_s * 1e9:
            raise Timeout(f"sim camera: no frame within {timeout_s:g} s")
        now = self._clock.now_ns()
        if now > t_exp + self._period_ns:  # we were late: frames in between were lost
            seq = (now - self._t0_ns) // self._period_ns
            t_exp = self._exposure_ns(seq)
        self._clock.sleep_until(t_exp)
        w_T_c = self._camera_pose()
        image = self._render(w_T_c, t_exp, seq)
        self._clock.sleep_until(t_exp + self._delay_ns)
        self._next_seq = seq + 1
        self._last = Frame(image=image, seq=int(seq), stamp_ns=int(t_exp), device_stamp_ns=None)
        return self._last

    def read_latest(self, max_age_s: float) -> Frame | None:
        f = self._last
        if f is None or self._clock.now_ns() - f.stamp_ns > max_age_s * 1e9:
            return None
        return f

    def _camera_pose(self) -> np.ndarray:
        """(4,4) w_T_c at this exposure; keeps the tool pose for the target (eye-to-hand)."""
        pose = self._pose_source()
        if pose is None:
            raise Timeout("sim camera: no robot pose yet")
        _, b_T_e = pose
        self._b_T_e = b_T_e
        return self._world.w_T_c(b_T_e, self._e_T_c)

    def _render(self, w_T_c: np.ndarray, t_exp_ns: int, seq: int) -> np.ndarray:
        t_s = (t_exp_ns - self._t0_ns) * 1e-9
        start = self._control_start_s()
        visible = start is None or not any(a <= t_s - start < b for a, b in self._hide)
        visible = visible and t_exp_ns >= self._hide_until_ns
        c_T_o = inv(w_T_c) @ self._world.w_T_o_at(t_s, self._b_T_e)
        opts = self._opts
        if self._wave > 0:
            g = 1.0 + self._wave * np.sin(2 * np.pi * t_s / self._wave_period_s)
            opts = RenderOptions(opts.background, opts.noise_sigma, opts.blur_sigma_px, opts.gain * g, opts.bias)
        rng = np.random.default_rng(self._seed * 1_000_003 + seq)
        return render_planar(self._texture, self.info.K, c_T_o, self.info.width, self.info.height,
                             opts, rng=rng, visible=visible)
