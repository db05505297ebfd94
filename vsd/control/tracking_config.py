"""The config tables of moving-target tracking: ``[control.observer]`` and ``[control.lq]``.

Parsed here (vsd/config.py calls :func:`parse_observer` and :func:`parse_lq`), so the schema of
the observer and the LQ servo sits next to their code.

``[control.observer]`` (used with ``control.target_motion = "kalman"``)::

    model = "constant_velocity"      # or "constant_acceleration"
    pixel_noise_px = 0.5             # 1-sigma image noise of a tracked point: the pose noise
                                     # comes from it (vsd.control.observer.pose_noise_from_pixels)
    q_translation = 0.001            # process noise, m^2/s^3 (CV) or m^2/s^5 (CA): a velocity
                                     # random walk of ~3 cm/s per sqrt(s); larger follows turns
                                     # sooner but passes more pixel noise to the law
    q_rotation = 0.0001              # rad^2/s^3 (CV) or rad^2/s^5 (CA)
    gate_chi2 = 16.266               # position innovation gate (chi-square, 3 dof, P = 0.999); 0: off
    max_consecutive_rejects = 3      # then the target really moved: restart at the measurement

``[control.lq]`` (the LQ servo, vsd/control/lq.py)::

    enabled = false
    q_error = 16.0                   # weight on the squared feature error
    r_command = 1.0                  # weight on the squared feature-velocity command
                                     # (lambda ~ sqrt(q / r) = 4 1/s; at 20 1/s the 0.5 px noise,
                                     # amplified by a 4-point interaction matrix, gave 28 px RMS)
"""

from __future__ import annotations

from dataclasses import dataclass

from vsd.control.observer import GATE_CHI2_3DOF_999, MODELS, ObserverParams


@dataclass(frozen=True)
class ObserverConfig:
    model: str = "constant_velocity"
    pixel_noise_px: float = 0.5
    q_translation: float = 1e-3
    q_rotation: float = 1e-4
    gate_chi2: float = GATE_CHI2_3DOF_999
    max_consecutive_rejects: int = 3

    def params(self) -> ObserverParams:
        return ObserverParams(model=self.model, q_translation=self.q_translation,
                              q_rotation=self.q_rotation, gate_chi2=self.gate_chi2,
                              max_consecutive_rejects=self.max_consecutive_rejects)


@dataclass(frozen=True)
class LQConfig:
    enabled: bool = False
    q_error: float = 16.0
    r_command: float = 1.0


def parse_observer(control) -> ObserverConfig:
    """``control``: the ``[control]`` Section; the defaults when ``[control.observer]`` is absent."""
    if not control.has("observer"):
        return ObserverConfig()
    s = control.sub("observer")
    d = ObserverConfig()
    out = ObserverConfig(
        model=s.str("model", d.model, choices=MODELS),
        pixel_noise_px=s.float("pixel_noise_px", d.pixel_noise_px, lo=0.0, lo_open=True, hi=100.0),
        q_translation=s.float("q_translation", d.q_translation, lo=0.0, lo_open=True, hi=1e6),
        q_rotation=s.float("q_rotation", d.q_rotation, lo=0.0, lo_open=True, hi=1e6),
        gate_chi2=s.float("gate_chi2", d.gate_chi2, lo=0.0, hi=1e6),
        max_consecutive_rejects=s.int("max_consecutive_rejects", d.max_consecutive_rejects, lo=1, hi=1000),
    )
    s.finish()
    return out


def parse_lq(control) -> LQConfig:
    """``control``: the ``[control]`` Section; the defaults (off) when ``[control.lq]`` is absent."""
    if not control.has("lq"):
        return LQConfig()
    s = control.sub("lq")
    d = LQConfig()
    out = LQConfig(
        enabled=s.bool("enabled", d.enabled),
        q_error=s.float("q_error", d.q_error, lo=0.0, lo_open=True, hi=1e12),
        r_command=s.float("r_command", d.r_command, lo=0.0, lo_open=True, hi=1e12),
    )
    s.finish()
    return out
