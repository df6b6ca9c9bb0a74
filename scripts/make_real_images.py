"""Rebuild ``tests/data/real_images/`` (the real-image set of issue 19) from its sources.

Usage: python scripts/make_real_images.py --skimage-git DIR --mapillary-tools-git DIR
       [--out tests/data/real_images]
Each ``DIR`` is a git directory (a clone, or a bare mirror) of
https://github.com/scikit-image/scikit-image and https://github.com/mapillary/mapillary_tools.
Every image is read with ``git show COMMIT:PATH`` at the pinned commit below, cropped (the
crops are fractions of the width and height), downscaled to 640 px wide (INTER_AREA) and
written as JPEG quality 85. ``index.csv`` lists each file with its split (``train``: used by
hard-negative fine-tuning; ``eval``: never trained on), the classes present in it (boxes of
those classes are not counted as false on a negative) and its source; ``LICENSES`` holds
each source's licence. The three berlin photos in ``../shared/data/real/phone-photos`` and
OpenSfM's ``data/lund`` are deliberately not in this set (tests and an independent check).
"""

from __future__ import annotations

import argparse
import csv
import subprocess
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

SKIMAGE = "scikit-image/scikit-image"
MAPILLARY = "mapillary/mapillary_tools"
SK_HEAD = "cbab80efc199faf8658270ea6750c0fb41dd6dc3"
SK_HDR = "abcdc4bef96403f6f11f105954339ad4940b9d8d"
MT_HEAD = "7c3dbb195f36545ae79720361dbc4e4408e33d0f"
LICENCE = {
    SKIMAGE: "CC0-1.0 / public domain per image (skimage.data docstrings); "
             "scikit-image itself BSD-3-Clause",
    MAPILLARY: "BSD-3-Clause (mapillary_tools LICENSE, Copyright (c) 2018, mapillary); "
               "photos taken by Mapillary for the tool's tests",
}
FULL = (0.0, 0.0, 1.0, 1.0)
QUADRANTS = {"tl": (0.0, 0.0, 0.5, 0.5), "tr": (0.5, 0.0, 1.0, 0.5),
             "bl": (0.0, 0.5, 0.5, 1.0), "br": (0.5, 0.5, 1.0, 1.0),
             "c": (0.25, 0.25, 0.75, 0.75)}


@dataclass(frozen=True)
class Item:
    name: str
    repo: str
    commit: str
    path: str
    split: str  # "train" | "eval"
    present: str  # space-separated class names in the scene (not counted as false)
    what: str
    licence_note: str
    crop: tuple[float, float, float, float] = FULL
    # hand-drawn boxes (class, x0, y0, x1, y1 in px of the written 640-wide image): when
    # given, every object of ours in the image is boxed and labels/<name>.txt is written
    boxes: tuple[tuple[str, int, int, int, int], ...] = ()


# mt_dsc00001 (640 x 360), boxed by eye on a 4x zoom with a 10 px grid (stop 13): the
# parked SUV (cut by the right edge), the silver car and the white van down the street;
# the stop sign with the street-name sign on its post, and the round sign on its post at
# the left. Cars further off are under 4 x 8 px (ignored by the AP) and not boxed.
MT_DSC00001_BOXES = (
    ("dynamic_obstacle", 451, 228, 640, 359),
    ("dynamic_obstacle", 321, 239, 336, 251),
    ("dynamic_obstacle", 368, 224, 385, 246),
    ("post", 496, 176, 518, 231),
    ("post", 300, 226, 309, 252),
)


def _sk(name: str, file: str, split: str, what: str, licence_note: str) -> Item:
    """An image of scikit-image's data at ``SK_HEAD``, none of our classes in it."""
    return Item(name, SKIMAGE, SK_HEAD, "src/_skimage2/data/" + file, split, "", what,
                licence_note)


def items() -> list[Item]:
    out = [
        Item("mt_dsc00001", MAPILLARY, MT_HEAD, "tests/data/images/DSC00001.JPG", "eval",
             "dynamic_obstacle post",
             "residential street, parked SUV and far cars, a stop sign, utility pole, trees",
             "BSD-3-Clause", boxes=MT_DSC00001_BOXES),
        Item("mt_dsc00497", MAPILLARY, MT_HEAD, "tests/data/images/DSC00497.JPG", "train", "",
             "residential corner: trees, bushes, a house, a wooden utility pole, road, sky",
             "BSD-3-Clause"),
    ]
    out += [Item(f"mt_dsc00497_{k}", MAPILLARY, MT_HEAD, "tests/data/images/DSC00497.JPG",
                 "train", "", f"crop {k} of mt_dsc00497", "BSD-3-Clause", box)
            for k, box in QUADRANTS.items()]
    out += [
        _sk("sk_brick", "brick.png", "train", "brick wall (facade)",
             "CC0 (CC0Textures Bricks25)"),
        _sk("sk_grass", "grass.png", "train", "grass (vegetation)",
             "CC0 (CC0Textures)"),
        _sk("sk_gravel", "gravel.png", "train", "gravel (ground)",
             "CC0 (CC0Textures Gravel04)"),
        _sk("sk_coffee", "coffee.png", "train",
             "coffee cup on a wooden table (interior)", "CC0 (photographer Rachel Michetti)"),
        _sk("sk_camera", "camera.png", "train",
             "photographer with a tripod, grass, buildings far off (grey)",
             "CC0 (photographer Lav Varshney)"),
        _sk("sk_clock_motion", "clock_motion.png", "train",
             "motion-blurred wall clock (interior)",
             "public domain (photographer Stefan van der Walt)"),
        _sk("sk_chelsea", "chelsea.png", "eval",
             "a cat on a sofa (interior)", "CC0 (photographer Stefan van der Walt)"),
        _sk("sk_rocket", "rocket.jpg", "eval",
             "rocket on its launch pad, towers, sky", "public domain (SpaceX)"),
        # added in stop 13: more varied textures and a night sky (train only)
        _sk("sk_hubble", "hubble_deep_field.jpg", "train",
             "Hubble eXtreme Deep Field: black sky, galaxies and stars",
             "public domain (NASA, skimage.data.hubble_deep_field)"),
        _sk("sk_coins", "coins.png", "train",
             "Greek coins on a grey background (grey)",
             "no known copyright restrictions (Brooklyn Museum, skimage.data.coins)"),
        _sk("sk_text", "text.png", "train",
             "hand-drawn text and corners on a grey background (grey)",
             "public domain (Wikipedia File:Corner.png, skimage.data.text)"),
        _sk("sk_horse", "horse.png", "train",
             "black silhouette of a horse on white",
             "CC0 (openclipart, Andreas Preuss, skimage.data.horse)"),
        _sk("sk_retina", "retina.jpg", "train",
             "fundus photograph of a retina: red disc on black",
             "CC0 (Mikael Haggstrom, Wikimedia Commons, skimage.data.retina)"),
        _sk("sk_cell", "cell.png", "train",
             "quantitative phase image of a cell, banding background (grey)",
             "CC0 (skimage.data.cell)"),
    ]
    out += [Item(f"sk_unis_ev{ev}", SKIMAGE, SK_HDR, f"skimage/data/UNIS_EV{ev}.jpg", "train",
                 "", f"UNIS building on Svalbard, mountain and sky, exposure EV{ev}",
                 "CC0 (photographer Pal Ellingsen, skimage.data.hdr_images)")
            for ev in ("-2", "0", "2")]
    return out


def _read(git_dir: Path, commit: str, path: str) -> np.ndarray:
    raw = subprocess.run(["git", "--git-dir", str(git_dir), "show", f"{commit}:{path}"],
                         check=True, capture_output=True).stdout
    img = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise SystemExit(f"cannot decode {commit}:{path}")
    return img


def _crop(img: np.ndarray, box: tuple[float, float, float, float], width: int) -> np.ndarray:
    h, w = img.shape[:2]
    x0, y0, x1, y1 = (round(box[0] * w), round(box[1] * h), round(box[2] * w),
                      round(box[3] * h))
    part = img[y0:y1, x0:x1]
    s = width / part.shape[1]
    return cv2.resize(part, (width, round(part.shape[0] * s)), interpolation=cv2.INTER_AREA)


def _write_labels(path: Path, boxes: tuple[tuple[str, int, int, int, int], ...], w: int,
                  h: int) -> None:
    """YOLO rows: class index, centre and size as fractions of the image."""
    from hdmap.mapping.types import CLASSES

    path.parent.mkdir(parents=True, exist_ok=True)
    rows = [f"{CLASSES.index(c)} {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} "
            f"{(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}" for c, x0, y0, x1, y1 in boxes]
    path.write_text("\n".join(rows) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--skimage-git", type=Path, required=True)
    ap.add_argument("--mapillary-tools-git", type=Path, required=True)
    ap.add_argument("--out", type=Path, default=Path("tests/data/real_images"))
    ap.add_argument("--width", type=int, default=640)
    a = ap.parse_args()
    gits = {SKIMAGE: a.skimage_git, MAPILLARY: a.mapillary_tools_git}
    (a.out / "images").mkdir(parents=True, exist_ok=True)
    rows = []
    for it in items():
        img = _crop(_read(gits[it.repo], it.commit, it.path), it.crop, a.width)
        cv2.imwrite(str(a.out / "images" / f"{it.name}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if it.boxes:
            _write_labels(a.out / "labels" / f"{it.name}.txt", it.boxes, img.shape[1],
                          img.shape[0])
        rows.append({"file": f"images/{it.name}.jpg", "split": it.split, "present": it.present,
                     "labelled": "yes" if it.boxes else "no", "what": it.what,
                     "repo": it.repo, "commit": it.commit,
                     "path": it.path, "crop": " ".join(f"{v:g}" for v in it.crop),
                     "licence": it.licence_note})
        print(f"{it.name}: {img.shape[1]}x{img.shape[0]}")
    with (a.out / "index.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


if __name__ == "__main__":
    main()
