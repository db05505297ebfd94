"""Teach by showing on an unknown planar scene (issue 14): the goal is a reference image, not a
model.  Offline closed loop on the ideal camera.

Each iteration the image homography ``G`` from the reference view to the current view is
estimated from matched points of the plane (cv2.findHomography; on the ideal camera the matches
are exact projections), decomposed (vsd.vision.homography.decompose) and disambiguated: the
course's visibility rule first, then temporal consistency (the normal n* closest to the one
chosen at the previous iteration; the first time, the face-on guess (0, 0, 1)).  From it, with a
rough guess ``d_star_guess_m`` of the plane's distance at the goal (the only metric input; a
wrong one scales the translational gain), the law gets:

- the object frame o := the desired camera frame c*, so ``cd_T_o = I`` and
  ``c_T_o = c_T_c* = (R, t/d* d*_guess)``;
- depths ``Z_i = rho_Z,i d*_guess`` with ``rho_Z,i = (H m*_i)_3``, the goal's Z* being d*_guess for
  every point, so the law's Z/Z* is the homography's rho_Z exactly (no normal involved: near the
  goal the normal is undetermined and, with noise, unstable).

That is exactly what the 2 1/2 D law (x, y, log rho_Z, theta u: no depth needed) and the
Deguchi and PBVS laws consume, so they run unchanged, model-free.  The stop rule still scores the
true projections against the reference image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from vsd.control.laws import Goal
from vsd.geometry.camera import pixels_to_normalized, project, transform_points
from vsd.geometry.se3 import hom, inv, rot_from_thetau
from vsd.sim.cases import Case
from vsd.sim.closed_loop import Measurement, simulate
from vsd.vision.homography import HomographyMotion, decompose, euclidean_homography, normalized, rho_z

MODEL_FREE_LAWS = ("2.5d", "deguchi", "pbvs")


def reference_goal(case: Case, d_star_guess_m: float) -> Goal:
    """The goal from the reference image alone: desired points, a face-on plane at the guessed
    distance for their Z*, and o := c* (``cd_T_o = I``)."""
    xy = pixels_to_normalized(case.K, case.desired_uv)
    return Goal(xy=xy, Z=np.full(len(xy), float(d_star_guess_m)), cd_T_o=np.eye(4))


class HomographyCamera:
    """A Measurer for :func:`vsd.sim.closed_loop.simulate`: the ideal camera's projections of
    the plane's points, turned into model-free inputs through the reference-to-current
    homography (module docstring).  ``chosen_normals`` records the disambiguation."""

    def __init__(self, case: Case, d_star_guess_m: float, texture_points: int = 0, noise_px: float = 0.0,
                 seed: int = 0):
        self.case = case
        self.d_star_guess_m = float(d_star_guess_m)
        self.noise_px = float(noise_px)
        self._rng = np.random.default_rng(seed)
        self._n_prev = np.array([0.0, 0.0, 1.0])
        self.chosen_normals: list[np.ndarray] = []
        # matched texture points on the plane (bilinear in its four corners), beside the corners
        P = case.points_w
        if texture_points and len(P) == 4:
            a, b = self._rng.uniform(0.0, 1.0, (2, texture_points))
            extra = ((1 - a) * (1 - b))[:, None] * P[0] + (a * (1 - b))[:, None] * P[1] \
                + (a * b)[:, None] * P[2] + ((1 - a) * b)[:, None] * P[3]
            self._plane_w = np.vstack([P, extra])
        else:
            self._plane_w = P
        self._plane_star_uv = project(case.K, transform_points(inv(case.w_T_cd), self._plane_w))

    def measure(self, w_T_c: np.ndarray, iteration: int) -> Measurement | None:
        K = self.case.K
        uv_plane = project(K, transform_points(inv(w_T_c), self._plane_w))
        if self.noise_px > 0:
            uv_plane = uv_plane + self._rng.normal(0.0, self.noise_px, uv_plane.shape)
        n_feat = len(self.case.points_w)
        uv = uv_plane[:n_feat]  # the servoed points: the first ones (the case's)
        uv_star = self.case.desired_uv
        method = cv2.RANSAC if len(uv_plane) > 4 else 0
        G, _ = cv2.findHomography(self._plane_star_uv.astype(np.float64), uv_plane.astype(np.float64), method, 3.0)
        if G is None:
            return None
        ms = normalized(K, uv_star)
        mc = normalized(K, uv)
        solutions = decompose(G, K)
        if not solutions:
            return None
        if all(np.linalg.norm(s.t_over_d) < 1e-9 or not np.all(np.isfinite(s.n_star)) for s in solutions):
            # a pure rotation (at the goal, H ~ I): t = 0 and the normal is undetermined: keep it
            motion = HomographyMotion(solutions[0].R, np.zeros(3), self._n_prev.copy())
        else:
            valid = [s for s in solutions if np.all(np.isfinite(s.n_star))]
            cands = [s for s in valid
                     if np.all(ms @ s.n_star > 0) and np.all(mc @ (s.R @ s.n_star) > 0)] or valid
            motion = max(cands, key=lambda s: float(s.n_star @ self._n_prev))
        self._n_prev = motion.n_star
        self.chosen_normals.append(motion.n_star.copy())
        H = euclidean_homography(G, K, uv_star)
        rho = rho_z(H, ms[:n_feat])
        # Z = rho_Z Z* with the goal's own Z* (reference_goal: d*_guess), so the law's Z/Z* is the
        # homography's rho_Z exactly, whatever the (noisy, near the goal undetermined) normal
        c_T_cd = hom(motion.R, motion.t_over_d * self.d_star_guess_m)
        return Measurement(xy=mc[:n_feat, :2] / mc[:n_feat, 2:], Z=rho * self.d_star_guess_m, c_T_o=c_T_cd, uv=uv)


@dataclass(frozen=True)
class StartStudy:
    """Convergence of one law over random starts: rate, steps and final errors, and each
    failure's stop reason."""

    law: str
    runs: int
    converged: int
    steps_median: float | None
    steps_max: int | None
    final_error_px_max: float | None
    failures: list


def random_start(case: Case, rng: np.random.Generator, max_angle_deg: float = 30.0,
                 max_offset_m: float = 0.2) -> Case:
    """The case with its start moved to a random pose within ``max_angle_deg`` (rotation about a
    random axis) and ``max_offset_m`` of the goal pose, keeping every point in front of the camera
    and inside the image."""
    for _ in range(1000):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = np.radians(rng.uniform(0.0, max_angle_deg))
        offset = rng.normal(size=3)
        offset *= rng.uniform(0.0, max_offset_m) / np.linalg.norm(offset)
        w_T_c0 = case.w_T_cd.copy()
        w_T_c0[:3, :3] = case.w_T_cd[:3, :3] @ rot_from_thetau(axis * angle)
        w_T_c0[:3, 3] = case.w_T_cd[:3, 3] + offset
        p_c = transform_points(inv(w_T_c0), case.points_w)
        if np.all(p_c[:, 2] > 0.05):
            uv = project(case.K, p_c)
            if np.all((uv[:, 0] >= 0) & (uv[:, 0] < case.width) & (uv[:, 1] >= 0) & (uv[:, 1] < case.height)):
                return Case(**{**case.__dict__, "name": f"{case.name}-random", "w_T_c0": w_T_c0})
    raise RuntimeError("no random start keeps the target in view")


def study(case: Case, law: str, starts: int = 20, seed: int = 0, d_star_guess_m: float | None = None,
          max_angle_deg: float = 30.0, max_offset_m: float = 0.2, max_iterations: int = 600,
          texture_points: int = 0, noise_px: float = 0.0, tolerance_px: float = 1.0) -> StartStudy:
    """``law`` teach-by-showing from ``starts`` random starts (``d_star_guess_m`` default: 1.5x the
    true distance, a deliberately wrong guess; ``texture_points`` matched points on the plane,
    ``noise_px`` Gaussian noise on every match)."""
    d_true = float(np.median(transform_points(inv(case.w_T_cd), case.points_w)[:, 2]))
    guess = d_star_guess_m if d_star_guess_m is not None else 1.5 * d_true
    return _run_starts(case, law, starts, seed, guess, max_angle_deg, max_offset_m, max_iterations, tolerance_px,
                       lambda start, k: HomographyCamera(start, guess, texture_points, noise_px, seed=seed * 1000 + k))


def _run_starts(case: Case, law: str, starts: int, seed: int, guess: float, max_angle_deg: float,
                max_offset_m: float, max_iterations: int, tolerance_px: float, make_camera) -> StartStudy:
    """``law`` from ``starts`` random starts of ``case`` toward the reference goal at ``guess``
    (m), each measured by ``make_camera(start_case, k)``."""
    rng = np.random.default_rng(seed)
    steps, finals, failures = [], [], []
    for k in range(starts):
        start = random_start(case, rng, max_angle_deg, max_offset_m)
        r = simulate(start, law, measurer=make_camera(start, k), goal=reference_goal(start, guess),
                     max_iterations=max_iterations, tolerance_px=tolerance_px)
        finals.append(r.final_feature_error_px)
        if r.converged:
            steps.append(r.iterations)
        else:
            failures.append({"start": k, "stop": r.stop_reason, "message": r.message,
                             "final_error_px": r.final_feature_error_px})
    finite = [f for f in finals if np.isfinite(f)]
    return StartStudy(law=law, runs=starts, converged=len(steps),
                      steps_median=float(np.median(steps)) if steps else None,
                      steps_max=int(max(steps)) if steps else None,
                      final_error_px_max=float(max(finite)) if finite else None, failures=failures)

# -- a non-planar scene: the essential matrix -------------------------------------------------
def box_case(case: Case, size_m: tuple[float, float, float] = (0.5, 0.3, 0.5), grid: int = 3) -> Case:
    """``case`` with its target replaced by points on three faces of a box (the face towards the
    desired camera and two side faces receding from it): a non-planar scene with no model."""
    sx, sy, sz = size_m
    g = np.linspace(-0.5, 0.5, grid)
    front = [(a * sx, 0.0, b * sz) for a in g for b in g]
    # the y axis of the world points away from the desired camera (it looks along +y)
    side = [(0.5 * sx, (c + 0.5) * sy, b * sz) for c in g[1:] for b in g]
    top = [(a * sx, (c + 0.5) * sy, 0.5 * sz) for c in g[1:] for a in g[:-1]]
    points = np.array(front + side + top, float)
    desired_uv = project(case.K, transform_points(inv(case.w_T_cd), points))
    return Case(**{**case.__dict__, "name": f"{case.name}-box", "points_w": points, "desired_uv": desired_uv})


def _reprojection_px(m, x1: np.ndarray, x2: np.ndarray, f_px: float) -> float:
    """RMS distance [px] between the current points and the triangulated points reprojected
    through the motion (Z1 h1 moved by (R, t)); inf if none projects."""
    X2 = (m.Z1[:, None] * np.column_stack([x1, np.ones(len(x1))])) @ m.R.T + m.t
    with np.errstate(divide="ignore", invalid="ignore"):
        r2 = np.sum((X2[:, :2] / X2[:, 2:] - x2) ** 2, axis=1)
    return float(np.sqrt(np.nanmean(r2)) * f_px) if np.isfinite(r2).any() else np.inf


def _rotation_only(b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """The rotation R minimising sum |b2 - R b1|^2 over unit bearing vectors (Kabsch)."""
    U, _, Vt = np.linalg.svd(b2.T @ b1)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


class EssentialCamera:
    """A Measurer for a non-planar scene without a model: the essential matrix between the
    reference and the current view by the course's eight-point algorithm
    (vsd.vision.epipolar), its motion by cheirality, the scale from one depth known at the
    reference (``Z_star_ref_m`` of the first point: a depth sensor or stereo at teach time).
    Near the goal the translation leaves no parallax and E is undetermined: when a rotation alone
    explains the views to within ``rotation_only_px`` RMS, t = 0 and rho_Z = 1.  o := c*, as for
    :class:`HomographyCamera`; Z = rho_Z d*_guess with rho_Z = Z/Z* from the motion (see measure)."""

    def __init__(self, case: Case, Z_star_ref_m: float, d_star_guess_m: float, noise_px: float = 0.0,
                 rotation_only_px: float = 0.05, seed: int = 0, essential: str = "5point"):
        self.case = case
        self.essential = essential
        self.Z_star_ref_m = float(Z_star_ref_m)
        self.d_star_guess_m = float(d_star_guess_m)
        self.noise_px = float(noise_px)
        self.rotation_only_px = float(rotation_only_px)
        self._rng = np.random.default_rng(seed)
        self.rotation_only_steps = 0

    def _motion(self, x1: np.ndarray, x2: np.ndarray):
        """The motion from E: OpenCV's five-point RANSAC (cv2.findEssentialMat, inlier threshold
        ``3 noise`` px, at least 0.5 px) refined by the eight-point algorithm on its inliers, and
        cheirality; or the eight-point algorithm alone on all points (``essential = "8point"``);
        None when degenerate."""
        from vsd.vision.epipolar import essential_8point, motion_from_essential

        try:
            if self.essential == "8point":
                return motion_from_essential(essential_8point(x1, x2), x1, x2)
            thr = max(3.0 * self.noise_px, 0.5) / self.case.K[0, 0]
            E, mask = cv2.findEssentialMat(x1, x2, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=thr)
            if E is None or E.shape[0] < 3:
                return None
            candidates = [E[3 * k:3 * k + 3] for k in range(E.shape[0] // 3)]
            inliers = mask.ravel().astype(bool) if mask is not None else np.ones(len(x1), bool)
            if inliers.sum() >= 8:
                # RANSAC keeps one minimal sample's solution, exact only without noise; the
                # eight-point least squares on its inliers is exact there but biased in noise:
                # both are candidates, the better reprojection wins
                try:
                    candidates.append(essential_8point(x1[inliers], x2[inliers]))
                except ValueError:
                    pass
        except cv2.error:
            return None
        best, best_res = None, np.inf
        for E_k in candidates:
            m = motion_from_essential(E_k, x1, x2)
            res = _reprojection_px(m, x1, x2, self.case.K[0, 0])
            if m.in_front == len(x1) and res < best_res:
                best, best_res = m, res
        return best

    def measure(self, w_T_c: np.ndarray, iteration: int) -> Measurement | None:
        K = self.case.K
        uv = project(K, transform_points(inv(w_T_c), self.case.points_w))
        uv_star = self.case.desired_uv
        if self.noise_px > 0:
            uv = uv + self._rng.normal(0.0, self.noise_px, uv.shape)
        x1 = normalized(K, uv_star)[:, :2]
        x2 = normalized(K, uv)[:, :2]
        b1 = np.column_stack([x1, np.ones(len(x1))])
        b2 = np.column_stack([x2, np.ones(len(x2))])
        b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
        b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
        R0 = _rotation_only(b1, b2)
        p = b1 @ R0.T
        residual_px = float(np.sqrt(np.mean(np.sum((p[:, :2] / p[:, 2:] - x2) ** 2, axis=1))) * K[0, 0])
        m = None
        if residual_px > self.rotation_only_px:
            m = self._motion(x1, x2)
            if m is not None:
                # model selection: the full motion only where it explains the views clearly better
                # than a rotation alone (a short baseline in pixel noise gives a wild E)
                residual_E_px = _reprojection_px(m, x1, x2, K[0, 0])
                if not (m.Z1[0] > 0 and m.in_front == len(x1) and residual_px > 2.0 * residual_E_px):
                    m = None
        if m is None:
            self.rotation_only_steps += 1
            R, t, rho = R0, np.zeros(3), np.ones(len(x2))
        else:
            scale = self.Z_star_ref_m / m.Z1[0]
            R, t = m.R, m.t * scale
            # rho_Z = Z2 / Z1 = (R h1)_3 + t_3 / Z1 exactly (X2 = R X1 + t, X1 = Z1 h1); only the
            # small t_3 / Z1 term needs the triangulated depth, which a short baseline and pixel
            # noise make unreliable: kept within [0.2, 5] x the known reference depth
            Z1 = m.Z1 * scale
            Z1 = np.where(np.isfinite(Z1) & (Z1 > 0), np.clip(Z1, 0.2 * self.Z_star_ref_m, 5.0 * self.Z_star_ref_m),
                          self.Z_star_ref_m)
            rho = (np.column_stack([x1, np.ones(len(x1))]) @ R.T)[:, 2] + t[2] / Z1
        return Measurement(xy=x2, Z=rho * self.d_star_guess_m, c_T_o=hom(R, t), uv=uv)


def essential_study(case: Case, law: str, starts: int = 20, seed: int = 0, noise_px: float = 0.0,
                    max_angle_deg: float = 30.0, max_offset_m: float = 0.2, max_iterations: int = 600,
                    rotation_only_px: float = 0.05, tolerance_px: float = 1.0) -> StartStudy:
    """``law`` on the box scene (:func:`box_case`) from ``starts`` random starts, the scale from the
    first point's true depth at the goal, d*_guess 1.5x the true distance."""
    box = box_case(case)
    Z_star = transform_points(inv(box.w_T_cd), box.points_w)[:, 2]
    guess = 1.5 * float(np.median(Z_star))
    return _run_starts(box, law, starts, seed, guess, max_angle_deg, max_offset_m, max_iterations, tolerance_px,
                       lambda start, k: EssentialCamera(start, float(Z_star[0]), guess, noise_px, rotation_only_px,
                                                        seed=seed * 1000 + k))
