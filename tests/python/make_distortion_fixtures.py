#!/usr/bin/env python3
"""Golden fixtures of lens distortion made with OpenCV, for
`schemas` (Intrinsics::project / back_project) to agree with.

Never run in CI (OpenCV is not in the test venv): run it by hand in a venv of
your own with `pip install opencv-python-headless numpy`, and commit
tests/fixtures/opencv_distortion.json.

For each camera (plumb_bob: k1 k2 p1 p2 k3; rational_polynomial: k1 k2 p1 p2
k3 k4 k5 k6, OpenCV's CALIB_RATIONAL_MODEL order):
- `project`: 3-D points in the optical frame -> raw pixels, cv2.projectPoints
  with rvec = tvec = 0;
- `undistort`: raw pixels -> normalised undistorted (x, y),
  cv2.undistortPoints with a tight criterion (OpenCV's plain
  undistortPoints stops after 5 fixed-point iterations, which is not
  converged for strong lenses; we compare with the converged answer).

usage: make_distortion_fixtures.py OUT.json
"""
import json
import sys

import cv2
import numpy as np

CAMERAS = [
    {
        "name": "realsense-like plumb_bob",
        "width": 640, "height": 480, "K": [615.3, 0, 322.4, 0, 615.9, 238.1, 0, 0, 1],
        "model": "plumb_bob", "D": [-0.11, 0.07, 8e-4, -6e-4, -0.02],
    },
    {
        "name": "strong plumb_bob",
        "width": 1280, "height": 720, "K": [640.0, 0, 641.5, 0, 641.0, 358.2, 0, 0, 1],
        "model": "plumb_bob", "D": [-0.28, 0.09, 1.2e-3, -8e-4, -0.015],
    },
    {
        "name": "zivid-like rational_polynomial",
        "width": 1944, "height": 1200, "K": [1781.0, 0, 971.2, 0, 1780.5, 601.3, 0, 0, 1],
        "model": "rational_polynomial", "D": [0.4, -0.2, 3e-4, 2e-4, 0.01, 0.45, -0.15, 0.02],
    },
    {
        "name": "wide rational_polynomial",
        "width": 848, "height": 480, "K": [420.0, 0, 424.3, 0, 421.0, 240.7, 0, 0, 1],
        "model": "rational_polynomial", "D": [0.9, -0.3, 5e-4, 7e-4, 0.05, 1.25, -0.12, 0.08],
    },
]


def main():
    rng = np.random.default_rng(20261215)
    out = {"opencv": cv2.__version__, "cameras": []}
    for cam in CAMERAS:
        k = np.array(cam["K"], dtype=np.float64).reshape(3, 3)
        d = np.array(cam["D"], dtype=np.float64)
        w, h = cam["width"], cam["height"]
        # Pixels over the whole image, corners and edges included.
        px = np.concatenate([
            np.stack([rng.uniform(0, w - 1, 60), rng.uniform(0, h - 1, 60)], axis=1),
            np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [w / 2, 0], [0, h / 2]], dtype=np.float64),
        ])
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
        und = cv2.undistortPoints(px.reshape(-1, 1, 2), k, d, None, None, None, crit).reshape(-1, 2)
        # Keep the pixels where OpenCV's iteration converged: reprojecting its
        # answer gives the pixel back (elsewhere the lens model folds over and
        # no answer is the answer).
        back, _ = cv2.projectPoints(
            np.stack([und[:, 0], und[:, 1], np.ones(len(und))], axis=1).reshape(-1, 1, 3),
            np.zeros(3), np.zeros(3), k, d)
        ok = np.abs(back.reshape(-1, 2) - px).max(axis=1) < 1e-9
        px, und = px[ok], und[ok]
        # 3-D points whose images fall inside the frame: the undistorted rays at random depths.
        z = rng.uniform(0.3, 3.0, len(und))
        pts = np.stack([und[:, 0] * z, und[:, 1] * z, z], axis=1)
        proj, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d)
        out["cameras"].append({
            **cam,
            "not_converged": int((~ok).sum()),
            "pixels": px.tolist(),
            "undistorted": und.tolist(),
            "points": pts.tolist(),
            "projected": proj.reshape(-1, 2).tolist(),
        })
    with open(sys.argv[1], "w") as f:
        json.dump(out, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
