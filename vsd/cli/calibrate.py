"""``vsd calibrate camera|hand-eye``: calibration from a folder of checkerboard images.

``vsd calibrate camera --images DIR --pattern 9x6 --square-m 0.025 [-o camera.toml]``
    intrinsics + distortion; writes a ``[camera]`` table in the daemon config's format.
``vsd calibrate hand-eye --images DIR --poses poses.json --pattern 9x6 --square-m 0.025
    [--camera camera.toml] [--method tsai] [--setup eye-in-hand] [-o hand_eye.toml]``
    images sorted by file name, paired with the robot poses (b_T_e) in the file's order; writes
    ``[robot] e_T_c``.  Without ``--camera`` the intrinsics are calibrated from the same images.

Exit codes: 0 ok, 2 bad input (one line on stderr).  The result also goes to stdout when no
``--output`` is given; a summary goes to stderr.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

from vsd.errors import ConfigError
from vsd.vision import calibrate as cal


def _pattern(text: str) -> tuple[int, int]:
    try:
        c, r = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--pattern must be COLSxROWS inner corners (e.g. 9x6), got {text!r}") from None
    if c < 2 or r < 2:
        raise ValueError("--pattern needs at least 2x2 inner corners")
    return c, r


def add_parser(sub) -> None:
    p = sub.add_parser("calibrate", help="camera and hand-eye calibration from checkerboard images")
    s = p.add_subparsers(dest="what", metavar="WHAT")
    for name, helptext in (("camera", "intrinsics and distortion"), ("hand-eye", "camera pose on the robot (AX = XB)")):
        q = s.add_parser(name, help=helptext)
        q.add_argument("--images", required=True, help="folder of checkerboard images (sorted by name)")
        q.add_argument("--pattern", default="9x6", help="inner corners COLSxROWS (default 9x6)")
        q.add_argument("--square-m", type=float, required=True, help="checkerboard square side (m)")
        q.add_argument("-o", "--output", help="write the TOML fragment here (default: stdout)")
        if name == "hand-eye":
            q.add_argument("--poses", required=True,
                           help="robot poses b_T_e, one per image: .json (4x4, [x y z rx ry rz], {xyz, rpy_deg}) or .csv/.txt")
            q.add_argument("--camera", help="TOML with a [camera] table (fx fy cx cy dist); default: calibrate from the images")
            q.add_argument("--method", default="tsai", choices=sorted(cal.HAND_EYE_METHODS))
            q.add_argument("--setup", default="eye-in-hand", choices=("eye-in-hand", "eye-to-hand"))
        else:
            q.add_argument("--k3", action="store_true", help="also estimate k3 (default: fixed at 0; 5 coefficients)")
            q.add_argument("--rational", action="store_true",
                           help="OpenCV's rational model: k1-k6, p1, p2 free (8 coefficients; wide-angle lenses)")
        q.set_defaults(func=run)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def _emit(text: str, output: str | None) -> None:
    if output:
        Path(output).write_text(text)
    else:
        sys.stdout.write(text)


def _check_fragment(text: str) -> None:
    """The fragment must merge into a valid daemon config (catches any format slip)."""
    from vsd.config import load_config

    load_config(None, overrides=tomllib.loads(text))


def run(args) -> int:
    try:
        pattern = _pattern(args.pattern)
        if not args.square_m > 0:
            raise ValueError("--square-m must be > 0")
        from vsd.cli.paths import output_path_problem

        problem = output_path_problem("--output", args.output)
        if problem:
            raise ValueError(problem)
        files = cal.list_images(args.images)
        # finding the board takes about a second per image: say what is going on
        print(f"vsd calibrate: finding the {pattern[0]}x{pattern[1]} board in {len(files)} images ...",
              file=sys.stderr, flush=True)
        images = [cal.read_grey(f) for f in files]
        names = [f.name for f in files]
        if args.what == "camera":
            c = cal.calibrate_camera(images, pattern, args.square_m, names, fix_k3=not args.k3,
                                     rational=args.rational)
            text = cal.camera_toml(c, str(args.images))
            _check_fragment(text)
            _emit(text, args.output)
            print(f"camera: {len(c.used)} views used, {len(c.rejected)} without a board"
                  f"{(' (' + ', '.join(c.rejected) + ')') if c.rejected else ''}; RMS {c.rms_px:.3f} px",
                  file=sys.stderr)
            return 0
        poses = cal.load_robot_poses(args.poses)
        if len(poses) != len(files):
            raise cal.CalibrationError(f"{args.poses}: {len(poses)} poses for {len(files)} images in {args.images}")
        if args.camera:
            K, dist = cal.parse_camera_toml(args.camera)
        else:
            c = cal.calibrate_camera(images, pattern, args.square_m, names)
            K, dist = c.K, c.dist
            print(f"intrinsics calibrated from the same images (RMS {c.rms_px:.3f} px)", file=sys.stderr)
        b_T_e, c_T_o, used, rejected = [], [], [], []
        for img, name, T in zip(images, names, poses):
            bp = cal.board_pose(img, pattern, args.square_m, K, dist)
            if bp is None:
                rejected.append(name)
                continue
            b_T_e.append(T)
            c_T_o.append(bp[0])
            used.append(name)
        he = cal.calibrate_hand_eye(b_T_e, c_T_o, args.method, args.setup, used, rejected)
        text = cal.hand_eye_toml(he, str(args.images))
        if args.setup == "eye-in-hand":
            _check_fragment(text)
        _emit(text, args.output)
        print(f"hand-eye: {len(used)} views used, {len(rejected)} without a board; target pose spread "
              f"{he.translation_rms_m * 1000:.2f} mm / {he.rotation_rms_deg:.3f} deg RMS", file=sys.stderr)
        return 0
    except (cal.CalibrationError, ConfigError, ValueError) as exc:
        print(f"vsd calibrate: {exc}", file=sys.stderr)
        return 2
