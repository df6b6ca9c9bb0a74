"""Rebuild ``tests/data/real_images/`` (the real-image set of issue 19) from its sources.

Usage: python scripts/make_real_images.py --git OWNER/NAME=DIR [--git ...]
       [--out tests/data/real_images]
Each ``DIR`` is a git directory (a clone, or a bare mirror) of https://github.com/OWNER/NAME,
one for every repository in ``items()`` (``--skimage-git DIR`` and ``--mapillary-tools-git
DIR`` still name the first two); ``python scripts/make_real_images.py --list-repos`` lists
them.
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
    # every object of ours boxed (default: when there are boxes); False with boxes: some are
    # boxed, not all (the labels are written, the photo is not scored or trained on as boxed)
    labelled: bool | None = None

    @property
    def complete(self) -> bool:
        return bool(self.boxes) if self.labelled is None else self.labelled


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


# Stop 15 (2026-12-13): street photos, boxed by hand (a 32 px grid, then 2-5x zooms with
# 8 / 16 px ticks; every box drawn back and checked), and dusk / sky negatives. Boxes are
# (class, x0, y0, x1, y1) in px of the written 640-wide image. Conventions: one box per
# vehicle at least 8 px high (dynamic_obstacle); a traffic light is its signal head; long
# lane and edge lines and guard rails / median barriers are NOT boxed (our markings and
# barriers are point objects: a stop line, a block), so they teach 'not this' and are in
# `present` (not counted as false); posts thinner than 8 px and lamp poles not boxed.
NEW = (
    Item('nyc_street', 'zzh8829/yolov3-tf2',
         '2784050f2fc1ff060f4c8b3ac2db231370569aa8',
         'data/street.jpg', 'eval',
         'dynamic_obstacle hydrant manhole pavement_marking_white_solid traffic_light',
         'NYC street at bus lane: city bus + sightseeing bus + taxi + van; hydrant; manhole; solid'
         ' bus-lane line; one traffic light head only ~7px (not boxed); tall lamp post not boxed',
         'MIT',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 140, 104, 257, 181),
             ('dynamic_obstacle', 176, 101, 201, 122),
             ('dynamic_obstacle', 208, 50, 388, 171),
             ('dynamic_obstacle', 433, 61, 640, 178),
             ('hydrant', 91, 156, 113, 198),
             ('manhole', 459, 239, 520, 253),
         )),
    Item('nyc5th_tl_crop', 'v-iashin/WebsiteYOLO',
         'cf6b3b3507589b963b20b3571dfa490ac1f4b86b',
         'data/street.jpg', 'train',
         'traffic_light traffic_light_pole post bus_stop_sign',
         'crop of NYC avenue: signal cluster hanging from mast arm; combined lamp/signal pole with'
         ' side arm + small signal; sign post; MTA bus stop sign (cut at bottom)',
         'MIT',
         crop=(0.7, 0.22, 1.0, 0.7), labelled=True,
         boxes=(
             ('traffic_light', 438, 201, 481, 318),
             ('traffic_light', 365, 200, 438, 322),
             ('traffic_light', 46, 480, 72, 538),
             ('traffic_light', 71, 482, 100, 537),
             ('traffic_light_pole', 362, 160, 389, 680),
             ('post', 84, 543, 99, 680),
             ('bus_stop_sign', 199, 607, 237, 680),
         )),
    Item('nyc5th_left_crop', 'v-iashin/WebsiteYOLO',
         'cf6b3b3507589b963b20b3571dfa490ac1f4b86b',
         'data/street.jpg', 'eval',
         'traffic_light traffic_light_pole post',
         'crop of same NYC avenue: 4 signal pairs hanging from mast arms (boxed); poles/sign '
         'posts/pedestrian signal NOT boxed',
         'MIT',
         crop=(0.0, 0.45, 0.42, 0.71), labelled=False,
         boxes=(
             ('traffic_light', 400, 85, 416, 130),
             ('traffic_light', 416, 88, 440, 128),
             ('traffic_light', 509, 170, 523, 198),
             ('traffic_light', 523, 169, 536, 198),
             ('traffic_light', 616, 192, 626, 214),
             ('traffic_light', 625, 192, 636, 214),
             ('traffic_light', 590, 208, 600, 225),
             ('traffic_light', 600, 208, 609, 225),
         )),
    Item('carnd_test1', 'udacity/CarND-Advanced-Lane-Lines',
         '91b080357290da37f533e2d0832f601c3e770d51',
         'test_images/test1.jpg', 'train',
         'dynamic_obstacle barrier',
         'dashcam on California freeway: 2 cars ahead + 2 oncoming; concrete median barrier with '
         'rail; right guard rail',
         'MIT',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 407, 206, 472, 247),
             ('dynamic_obstacle', 527, 202, 635, 252),
             ('dynamic_obstacle', 29, 222, 70, 246),
             ('dynamic_obstacle', 215, 208, 234, 219),
         )),
    Item('carnd_test5', 'udacity/CarND-Advanced-Lane-Lines',
         '91b080357290da37f533e2d0832f601c3e770d51',
         'test_images/test5.jpg', 'eval',
         'dynamic_obstacle barrier',
         'dashcam on freeway with tree shadows: 2 cars ahead + 1 oncoming; concrete median barrier',
         'MIT',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 407, 205, 469, 244),
             ('dynamic_obstacle', 542, 200, 640, 257),
             ('dynamic_obstacle', 163, 209, 189, 222),
         )),
    Item('carnd_whiteright', 'udacity/CarND-LaneLines-P1',
         'ce5681be7ef8140560c0e464ef2da611e40b4fc9',
         'test_images/solidWhiteRight.jpg', 'train',
         'dynamic_obstacle pavement_marking_white_solid',
         'dashcam on freeway: 7 cars; solid white right edge line',
         'MIT',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 0, 190, 61, 240),
             ('dynamic_obstacle', 202, 198, 225, 217),
             ('dynamic_obstacle', 241, 203, 257, 217),
             ('dynamic_obstacle', 273, 201, 294, 219),
             ('dynamic_obstacle', 317, 198, 329, 210),
             ('dynamic_obstacle', 179, 201, 193, 210),
             ('dynamic_obstacle', 300, 201, 315, 210),
         )),
    Item('trt_cars_sky', 'justincdavis/trtutils',
         '471d1e925fd7ea41469d3a692bf5ac6c479206ca',
         'data/cars.jpeg', 'train',
         'dynamic_obstacle barrier pavement_marking_white_solid',
         'motorway from overpass at golden hour with large evening sky: 12 vehicles; 3 guard '
         'rails; 3 solid edge lines; cars <8px not boxed',
         'MIT',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 199, 511, 232, 540),
             ('dynamic_obstacle', 273, 490, 296, 508),
             ('dynamic_obstacle', 358, 479, 379, 496),
             ('dynamic_obstacle', 411, 472, 427, 487),
             ('dynamic_obstacle', 439, 496, 464, 513),
             ('dynamic_obstacle', 486, 520, 525, 544),
             ('dynamic_obstacle', 379, 453, 388, 462),
             ('dynamic_obstacle', 394, 442, 403, 450),
             ('dynamic_obstacle', 411, 432, 428, 442),
             ('dynamic_obstacle', 236, 563, 282, 607),
             ('dynamic_obstacle', 481, 647, 587, 734),
             ('dynamic_obstacle', 609, 647, 640, 697),
         )),
    Item('trt_street_br', 'justincdavis/trtutils',
         '471d1e925fd7ea41469d3a692bf5ac6c479206ca',
         'data/street.jpg', 'eval',
         'dynamic_obstacle pavement_marking_white_solid barrier',
         'crop (bottom-right quarter) of elevated view of busy Chinese intersection: 12 cars '
         'boxed; one solid lane line and sidewalk railing boxed; other lane lines and small orange'
         ' objects not boxed',
         'MIT',
         crop=(0.5, 0.5, 1.0, 1.0), labelled=False,
         boxes=(
             ('dynamic_obstacle', 0, 3, 70, 85),
             ('dynamic_obstacle', 95, 5, 180, 93),
             ('dynamic_obstacle', 230, 10, 334, 97),
             ('dynamic_obstacle', 330, 17, 443, 119),
             ('dynamic_obstacle', 180, 0, 232, 26),
             ('dynamic_obstacle', 255, 0, 350, 22),
             ('dynamic_obstacle', 137, 97, 257, 223),
             ('dynamic_obstacle', 0, 82, 108, 222),
             ('dynamic_obstacle', 455, 152, 634, 297),
             ('dynamic_obstacle', 40, 240, 170, 360),
             ('dynamic_obstacle', 200, 227, 370, 360),
             ('dynamic_obstacle', 369, 305, 538, 360),
         )),
    Item('paddle_car_sunset', 'PaddlePaddle/PaddleDetection',
         '666f597fd00d3157e84dd9fb2dd3f40bf9918ebc',
         'demo/car.jpg', 'train',
         'dynamic_obstacle',
         'red vintage convertible on country road at sunset with bright sky',
         'Apache-2.0 (repo); original source unknown',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 167, 111, 626, 321),
         )),
    Item('sam2_cars', 'facebookresearch/sam2',
         '2b90b9f5ceec907a1c18123530e92e794ad901a4',
         'notebooks/images/cars.jpg', 'train',
         'dynamic_obstacle pavement_marking_white_solid post',
         'two vintage cars in Havana under dull evening sky; faded white line; thin sign post '
         '(~4px) not boxed',
         'Apache-2.0',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 74, 143, 385, 301),
             ('dynamic_obstacle', 376, 84, 640, 405),
         )),
    Item('sam2_truck', 'facebookresearch/sam2',
         '2b90b9f5ceec907a1c18123530e92e794ad901a4',
         'notebooks/images/truck.jpg', 'eval',
         'dynamic_obstacle',
         'white pickup truck parked at kerb in front of red wall',
         'Apache-2.0',
         labelled=True,
         boxes=(
             ('dynamic_obstacle', 30, 100, 609, 304),
         )),
    Item('darknet_dog', 'pjreddie/darknet',
         'f6afaabcdf85f77e7aff2ec55c020c0e297c77f9',
         'data/dog.jpg', 'eval',
         'dynamic_obstacle',
         'dog and bicycle on porch; white pickup truck in street behind (boxed); possible '
         'scooter/motorbike hidden in bushes at left not boxed',
         'public-domain (YOLO LICENSE v2: Darknet is public domain)',
         labelled=False,
         boxes=(
             ('dynamic_obstacle', 388, 63, 563, 141),
         )),
    Item('ns_hoover_night', 'jcjohnson/neural-style',
         '07c4b8299f8fbdafec0c514fc820ff1d7ff62e46',
         'examples/inputs/hoovertowernight.jpg', 'train',
         '',
         'Hoover Tower and arcade against deep-blue twilight sky',
         'MIT (repo); original photographer unknown',
         labelled=False,
         boxes=()),
    Item('ns_golden_gate', 'jcjohnson/neural-style',
         '07c4b8299f8fbdafec0c514fc820ff1d7ff62e46',
         'examples/inputs/golden_gate.jpg', 'eval',
         'dynamic_obstacle',
         'Golden Gate Bridge with evening sky; cars on deck only ~4px (below size limit, none '
         'boxed)',
         'MIT (repo); original photographer unknown',
         labelled=False,
         boxes=()),
    Item('ns_tubingen', 'jcjohnson/neural-style',
         '07c4b8299f8fbdafec0c514fc820ff1d7ff62e46',
         'examples/inputs/tubingen.jpg', 'train',
         '',
         'Tuebingen riverside facades under blue sky',
         'MIT (repo); original photographer unknown',
         labelled=False,
         boxes=()),
    Item('unsplash_sunset_pier', 'elementary/wallpapers',
         'f28b86144ba01d788ac61ad198ca16fa9477913f',
         'backgrounds/Sunset by the Pier.jpg', 'train',
         '',
         'wooden pier into lake under purple-orange sunset sky',
         'CC0-1.0 (Unsplash pre-June-2017 per repo debian/copyright)',
         labelled=False,
         boxes=()),
    Item('unsplash_bluesky_mountain', 'elementary/wallpapers',
         '47b25c2268ff011af74628dedc00d66e73fe051e',
         'backgrounds/Ryan Schroeder.jpg', 'eval',
         '',
         'snowy mountains under deep teal-blue sky with moon (Ryan Schroeder)',
         'CC0-1.0 (Unsplash public domain per repo debian/copyright)',
         labelled=False,
         boxes=()),
    Item('lightglue_facade', 'cvg/LightGlue',
         '1fd587b6f5a7a0befd31188f1e5d2f05740006d7',
         'assets/DSC_0410.JPG', 'train',
         '',
         'university building facade with steps; freestanding notice board and feather flag (not '
         'our classes)',
         'Apache-2.0',
         labelled=False,
         boxes=()),
    Item('darknet_horses', 'pjreddie/darknet',
         'f6afaabcdf85f77e7aff2ec55c020c0e297c77f9',
         'data/horses.jpg', 'train',
         '',
         'horses on grassland, cloudy sky',
         'public-domain (YOLO LICENSE v2)',
         labelled=False,
         boxes=()),
    Item('darknet_person', 'pjreddie/darknet',
         'f6afaabcdf85f77e7aff2ec55c020c0e297c77f9',
         'data/person.jpg', 'train',
         'dynamic_obstacle',  # people: dynamic obstacles since issue 25
         'person with dog and horse on grassland',
         'public-domain (YOLO LICENSE v2)',
         labelled=False,
         boxes=()),
    Item('darknet_kite', 'pjreddie/darknet',
         'f6afaabcdf85f77e7aff2ec55c020c0e297c77f9',
         'data/kite.jpg', 'eval',
         'dynamic_obstacle',  # people: dynamic obstacles since issue 25
         'beach with kite surfers, overcast sky',
         'public-domain (YOLO LICENSE v2)',
         labelled=False,
         boxes=()),
    Item('trt_people_park', 'justincdavis/trtutils',
         '471d1e925fd7ea41469d3a692bf5ac6c479206ca',
         'data/people.jpeg', 'train',
         'dynamic_obstacle',  # people: dynamic obstacles since issue 25
         'three people walking on park path (source only 275x183 - upscaled, blurry)',
         'MIT (repo); original source unknown',
         labelled=False,
         boxes=()),
)


def _sk(name: str, file: str, split: str, what: str, licence_note: str,
        present: str = "") -> Item:
    """An image of scikit-image's data at ``SK_HEAD`` (none of our classes in it unless
    ``present`` says)."""
    return Item(name, SKIMAGE, SK_HEAD, "src/_skimage2/data/" + file, split, present, what,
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
    # the br crop holds the far parked car (a dynamic obstacle since issue 25)
    out += [Item(f"mt_dsc00497_{k}", MAPILLARY, MT_HEAD, "tests/data/images/DSC00497.JPG",
                 "train", "dynamic_obstacle" if k == "br" else "", f"crop {k} of mt_dsc00497",
                 "BSD-3-Clause", box)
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
             "CC0 (photographer Lav Varshney)", "dynamic_obstacle"),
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
    return out + list(NEW)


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
    # boxed on a copy that may have been a pixel taller or wider (rounding of the crop)
    boxes = tuple((c, max(x0, 0), max(y0, 0), min(x1, w), min(y1, h))
                  for c, x0, y0, x1, y1 in boxes)
    rows = [f"{CLASSES.index(c)} {(x0 + x1) / 2 / w:.6f} {(y0 + y1) / 2 / h:.6f} "
            f"{(x1 - x0) / w:.6f} {(y1 - y0) / h:.6f}" for c, x0, y0, x1, y1 in boxes]
    path.write_text("\n".join(rows) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--git", action="append", default=[], metavar="OWNER/NAME=DIR",
                    help="a git directory of that repository (repeat)")
    ap.add_argument("--skimage-git", type=Path)
    ap.add_argument("--mapillary-tools-git", type=Path)
    ap.add_argument("--list-repos", action="store_true", help="the repositories needed")
    ap.add_argument("--out", type=Path, default=Path("tests/data/real_images"))
    ap.add_argument("--width", type=int, default=640)
    a = ap.parse_args()
    needed = sorted({it.repo for it in items()})
    if a.list_repos:
        print("\n".join(needed))
        return
    gits = {repo: Path(d) for repo, _, d in (g.partition("=") for g in a.git)}
    if a.skimage_git:
        gits[SKIMAGE] = a.skimage_git
    if a.mapillary_tools_git:
        gits[MAPILLARY] = a.mapillary_tools_git
    missing = [r for r in needed if r not in gits]
    if missing:
        raise SystemExit("no --git for: " + ", ".join(missing))
    (a.out / "images").mkdir(parents=True, exist_ok=True)
    rows = []
    for it in items():
        img = _crop(_read(gits[it.repo], it.commit, it.path), it.crop, a.width)
        cv2.imwrite(str(a.out / "images" / f"{it.name}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if it.boxes:
            _write_labels(a.out / "labels" / f"{it.name}.txt", it.boxes, img.shape[1],
                          img.shape[0])
        rows.append({"file": f"images/{it.name}.jpg", "split": it.split, "present": it.present,
                     "labelled": "yes" if it.complete else "no", "what": it.what,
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
