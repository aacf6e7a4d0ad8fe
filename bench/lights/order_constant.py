"""Measure the constant C of the area-source order rule ``err <= C rho^(-2n)`` (radiosity/area.py).

A 1 m x 1 m Lambertian rectangle and a 0.5 m disk (luminance 1) are integrated with fixed
orders n x n at receivers above, beside and below their plane (normals up, tilted, sideways),
and compared with the closed forms of ``radiosity.analytic``. For each case the ratio
``err * rho^(2n)`` is recorded (``rho`` from the receiver's distance to the face, as the rule
computes it); C is their maximum over cases whose error is above round-off. Run:

    python3 bench/lights/order_constant.py
"""

from __future__ import annotations

import math

import numpy as np

from radiosity.analytic import disk_illuminance_parallel, polygon_illuminance
from radiosity.area import AreaLuminaire, disk_shape, rect_shape
from radiosity.lights import LambertianIntensity


def rho_of(extent, d):
    q = 2 * d / extent
    return q + math.sqrt(q * q + 1)


def main():
    rng = np.random.default_rng(1)
    rect = AreaLuminaire("rect", np.zeros(3), np.eye(3), LambertianIntensity(1.0),
                         shape=rect_shape(1.0, 1.0))
    disk = AreaLuminaire("disk", np.zeros(3), np.eye(3), LambertianIntensity(math.pi * 0.25),
                         shape=disk_shape(0.5))
    verts = np.array([[-.5, -.5, 0], [.5, -.5, 0], [.5, .5, 0], [-.5, .5, 0]])
    worst = {}
    for _ in range(150):
        h = 10 ** rng.uniform(-1.3, 0.8)
        s = rng.uniform(0, 1.5)
        ang = rng.uniform(0, 2 * math.pi)
        x = np.array([s * math.cos(ang), s * math.sin(ang), -h])
        tilt = rng.uniform(0, 1.2)
        n = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
        n /= np.linalg.norm(n)
        truth = polygon_illuminance(x, n, verts)
        d = float(np.linalg.norm(np.maximum(np.abs(x) - [0.5, 0.5, 0], 0)))
        side = (verts - x) @ n
        cut = side.min() < 0 < side.max()  # the receiver's plane cuts the emitter: a kink
        if truth <= 0:
            continue
        for order in (1, 2, 3, 4, 6, 8, 12, 16):
            w, nn, wt = rect._nodes((order, order), rect._local(x[None]))
            e = rect._kernel(x[None], n[None], w, nn, wt).sum()
            err = abs(e - truth) / truth
            if err > 1e-9:
                c = err * rho_of(1.0, d) ** (2 * order)
                key = "rect, receiver plane cuts it" if cut else "rect"
                worst[key] = max(worst.get(key, 0), c)
        # disk, parallel receiver
        xd = np.array([s, 0.0, -h])
        truth = disk_illuminance_parallel(h, s, 0.5)
        dd = float(np.linalg.norm(np.maximum(np.abs(xd) - [0.5, 0.5, 0], 0)))
        for order in (1, 2, 3, 4, 6, 8, 12, 16):
            w, nn, wt = disk._nodes((order, order), disk._local(xd[None]))
            e = disk._kernel(xd[None], np.array([[0, 0, 1.0]]), w, nn, wt).sum()
            err = abs(e - truth) / truth
            if err > 1e-9:
                c = err * min(rho_of(0.5, dd), rho_of(2 * math.pi * 0.5, dd)) ** (2 * order)
                worst["disk"] = max(worst.get("disk", 0), c)
    print({k: round(v, 3) for k, v in worst.items()})


if __name__ == "__main__":
    main()
