"""Regenerate the example images in examples/ (simple man-made scenes drawn with
OpenCV; our own, no photos). `python examples/make_images.py`"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

OUT = Path(__file__).resolve().parent
W, H = 480, 360


def facade() -> np.ndarray:
    img = np.full((H, W, 3), (200, 170, 120), np.uint8)  # sky (BGR)
    cv2.rectangle(img, (60, 40), (420, 360), (90, 110, 150), -1)  # building
    cv2.rectangle(img, (60, 40), (420, 60), (60, 70, 100), -1)  # cornice
    for row in range(4):
        for col in range(5):
            x, y = 85 + col * 68, 85 + row * 62
            cv2.rectangle(img, (x, y), (x + 40, y + 40), (60, 50, 40), -1)
            cv2.rectangle(img, (x, y), (x + 40, y + 40), (230, 230, 230), 3)
            cv2.line(img, (x + 20, y), (x + 20, y + 40), (230, 230, 230), 2)
    cv2.rectangle(img, (215, 300), (265, 360), (40, 60, 90), -1)  # door
    return img


def corridor() -> np.ndarray:
    img = np.full((H, W, 3), (150, 150, 150), np.uint8)
    vx, vy = 250, 170
    cv2.rectangle(img, (vx - 60, vy - 45), (vx + 60, vy + 45), (210, 210, 210), -1)  # far wall
    floor = np.array([[0, H], [W, H], [vx + 60, vy + 45], [vx - 60, vy + 45]], np.int32)
    cv2.fillPoly(img, [floor], (80, 100, 120))
    ceiling = np.array([[0, 0], [W, 0], [vx + 60, vy - 45], [vx - 60, vy - 45]], np.int32)
    cv2.fillPoly(img, [ceiling], (225, 225, 225))
    for t in np.linspace(0.15, 0.85, 5):  # doors on the left wall
        x = int(vx - 60 - (vx - 60) * (1 - t))
        h = int(45 + (H / 2) * (1 - t) * 0.9)
        cv2.rectangle(img, (x, vy - h // 2), (x + max(6, int(40 * (1 - t))), vy + h), (50, 80, 120), -1)
    for t in np.linspace(0.1, 0.9, 6):  # ceiling lights
        x0, x1 = int(vx - 40 * t - 80 * (1 - t) * 2), int(vx + 40 * t + 80 * (1 - t) * 2)
        y = int(vy - 45 - (vy - 45) * (1 - t) * 0.9)
        cv2.line(img, (x0, y), (x1, y), (255, 255, 255), 3)
    return img


def desk() -> np.ndarray:
    img = np.full((H, W, 3), (60, 90, 130), np.uint8)  # wooden table
    rng = np.random.default_rng(3)
    for _ in range(6):
        cx, cy = rng.integers(60, W - 60), rng.integers(60, H - 60)
        w, h, a = rng.integers(40, 120), rng.integers(30, 90), rng.uniform(0, 180)
        box = cv2.boxPoints(((float(cx), float(cy)), (float(w), float(h)), float(a))).astype(np.int32)
        cv2.fillPoly(img, [box], tuple(int(c) for c in rng.integers(90, 250, 3)))
        cv2.polylines(img, [box], True, (30, 30, 30), 2)
    return img


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    f = facade()
    # A second view of the facade (a homography), for examples/match_pair.py.
    src = np.float32([[0, 0], [W, 0], [W, H], [0, H]])
    dst = np.float32([[30, 10], [W - 10, 40], [W - 30, H - 20], [10, H]])
    f2 = cv2.warpPerspective(f, cv2.getPerspectiveTransform(src, dst), (W, H), borderMode=cv2.BORDER_REPLICATE)
    for name, img in {"facade_1.png": f, "facade_2.png": f2, "corridor.png": corridor(), "desk.png": desk()}.items():
        cv2.imwrite(str(OUT / name), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        print("wrote", OUT / name)


if __name__ == "__main__":
    main()
