"""The demo's pictures: the drives with what was found against the map (in the manner of the
paper's map figures), the position errors of the added objects, and the time per stage."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hdmap.geo.geodesy import enu_from_geodetic

STYLE = {"add": ("#1a9850", "^", "added"), "delete": ("#d73027", "x", "deleted"),
         "move": ("#fc8d59", "s", "moved")}


def write_plots(out: Path, world: Any, fcs: dict[str, dict[str, Any]],
                report: dict[str, Any]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    origin = np.array(world.origin_llh)

    def enu(lonlat: list[list[float]]) -> np.ndarray:
        a = np.array([[p[1], p[0], p[2] if len(p) > 2 else 0.0] for p in lonlat])
        return enu_from_geodetic(a, origin) if len(a) else np.empty((0, 3))

    files = []
    fig, ax = plt.subplots(figsize=(10, 6), dpi=110)
    for b in world.buildings:
        c, h = np.array(b.centre[:2]), np.array(b.half[:2])
        (x0, y0), (x1, y1) = c - h, c + h
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color="#e0e0e0", zorder=0))
    for f in fcs["sessions"]["features"]:
        xy = enu(f["geometry"]["coordinates"])
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], lw=0.8, alpha=0.6, zorder=1)
    objs = [f for f in fcs["objects"]["features"] if f["properties"].get("status") == "active"]
    if objs:
        xy = enu([f["geometry"]["coordinates"] for f in objs])
        ax.scatter(xy[:, 0], xy[:, 1], s=8, c="#4575b4", label="map objects", zorder=2)
    for action, (color, marker, label) in STYLE.items():
        feats = [f for f in fcs["changes"]["features"] if f["properties"]["action"] == action]
        if feats:
            xy = enu([f["geometry"]["coordinates"] for f in feats])
            ax.scatter(xy[:, 0], xy[:, 1], s=70, c=color, marker=marker, label=label, zorder=4)
    planted_add = [lm for lm in world.after if lm.object_id in set(world.added)]
    planted_del = [lm for lm in world.before if lm.object_id in set(world.removed)]
    for items, label in ((planted_add, "planted add"), (planted_del, "planted delete")):
        if items:
            c = np.array([lm.box.centre[:2] for lm in items])
            ax.scatter(c[:, 0], c[:, 1], s=160, facecolors="none", edgecolors="k",
                       linewidths=1, label=label, zorder=3,
                       marker="o" if "add" in label else "D")
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("drives, map objects and the changes found")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    files.append(_save(fig, out / "map.png"))

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    errs = report.get("position_errors_m") or []
    ax.hist(errs, bins=[0.1 * i for i in range(21)], color="#1a9850")
    ax.set_xlabel("added object: distance to the planted one (m)")
    ax.set_ylabel("objects")
    ax.set_title(f"position errors of added objects (n={len(errs)})")
    files.append(_save(fig, out / "position_errors.png"))

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    stages = report["stage_seconds"]
    ax.barh(list(stages), list(stages.values()), color="#4575b4")
    ax.invert_yaxis()
    ax.set_xlabel("seconds, all sessions")
    ax.set_title(f"time per stage (real-time factor {report['real_time_factor']})")
    files.append(_save(fig, out / "stages.png"))
    return files


def _save(fig: Any, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path.name
