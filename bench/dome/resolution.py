"""The dome quadrature's resolution between nearby receivers (radiosity.dome), per preset.

An adaptive quadrature makes discrete decisions (which cells to split), so its value jumps as
a receiver moves, even where the light itself is smooth. The radiosity solver compares an
element's three-point rule with its centroid to decide where the direct light varies; this
measures what that comparison reads from the quadrature alone: for 150 random equilateral
triangles of 1 cm (and 5 cm) on the floor of a closed 2 m box with a 0.5 m ceiling window, on
the floor and the north wall of ``stages/daylit_room.usda``'s geometry (its lat-long sky), the
relative difference ``|mean(3 points) - centroid| / max`` (median, 90 %, 95 %, max). The true
difference on the box floor is below 5e-5 (the window's closed form). The presets'
``dome_resolution`` is the worst 95 % value at 1 cm, rounded up.

    PYTHONPATH=. python3 bench/dome/resolution.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "stages")]

from radiosity.dome import DomeLuminaire  # noqa: E402
from radiosity.quality import PRESETS  # noqa: E402
from radiosity.visibility import Occluders  # noqa: E402


def room_occluders() -> Occluders:
    """stages/daylit_room.usda's room: 5 x 4 x 2.8 m, a 2 x 1.4 m window in the y = 0 wall."""
    import make_stages as ms

    parts = ms.box([0, 0, 0], [5, 4, 2.8], 0.25, inward=True)
    south = [ms.quad_grid((x0, 0.0, z0), (0.0, 0.0, z1 - z0), (x1 - x0, 0.0, 0.0), 4, 4)
             for x0, x1, z0, z1 in ((0.0, 5.0, 0.0, 0.9), (0.0, 5.0, 2.3, 2.8),
                                    (0.0, 1.5, 0.9, 2.3), (3.5, 5.0, 0.9, 2.3))]
    pts, tris, off = [], [], 0
    for p, q in [parts[0], parts[1]] + south + list(parts[3:]):
        pts.append(p)
        tris.append(np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]) + off)
        off += len(p)
    return Occluders(np.concatenate(pts), np.concatenate(tris))


def triangles(c: np.ndarray, h: float, on_floor: bool) -> np.ndarray:
    """Three vertices and the centroid (k * 4, 3) of triangles of circumradius h about c."""
    s = 0.5 * np.sqrt(3.0)
    off = (np.array([[h, 0, 0], [-h / 2, h * s, 0], [-h / 2, -h * s, 0]]) if on_floor
           else np.array([[h, 0, 0], [-h / 2, 0, h * s], [-h / 2, 0, -h * s]]))
    return np.concatenate([c[:, None] + off[None], c[:, None]], 1).reshape(-1, 3)


def main() -> None:
    from test_dome import _box_with_window
    from usdgonio.usd.usdlux import dome_image

    box, _ = _box_with_window()
    room = room_occluders()
    sky_map = dome_image(str(ROOT / "stages" / "textures" / "sky_overcast.exr"))
    to_z = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # the stage's rotateX 90
    rng = np.random.default_rng(3)
    k = 150
    cases = [("box floor", box, np.column_stack([rng.uniform(0.1, 1.9, k),
                                                 rng.uniform(0.1, 1.9, k), np.full(k, 1e-3)]),
              True, None),
             ("room floor", room, np.column_stack([rng.uniform(0.1, 4.9, k),
                                                   rng.uniform(0.1, 3.9, k), np.full(k, 1e-3)]),
              True, sky_map),
             ("room north wall", room, np.column_stack([rng.uniform(0.1, 4.9, k),
                                                        np.full(k, 3.999),
                                                        rng.uniform(0.1, 2.7, k)]),
              False, sky_map)]
    for q in PRESETS.values():
        worst = 0.0
        for name, occ, c, floor, image in cases:
            for h in (0.01, 0.05):
                x = triangles(c, h, floor)
                n = np.tile([0, 0, 1.0] if floor else [0, -1.0, 0], (len(x), 1))
                dome = DomeLuminaire("sky", 1000.0, rotation=to_z, image=image,
                                     samples=q.dome_samples, depth=q.dome_depth)
                e = dome.direct(x, n, occ)[0].reshape(k, 4)
                ok = e[:, 3] > 0
                a, b = e[ok, :3].mean(1), e[ok, 3]
                d = np.abs(a - b) / np.maximum(a, b)
                p = np.quantile(d, [0.5, 0.9, 0.95])
                if h == 0.01:
                    worst = max(worst, p[2])
                print(f"{q.name:7s} {q.dome_samples}/{q.dome_depth} {name:16s} {h * 100:.0f} cm: "
                      f"median {p[0]:.2e} 90 % {p[1]:.2e} 95 % {p[2]:.2e} max {d.max():.2e}")
        print(f"{q.name}: worst 95 % at 1 cm {worst:.3f} (dome_resolution {q.dome_resolution})")


if __name__ == "__main__":
    main()
