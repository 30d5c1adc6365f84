"""Random push episodes for the Box2D C++ oracle (see box2d_cpp_driver.cpp).

Usage: python3 make_inputs.py COUNT SEED > inputs.txt

Alternates push3 and push4 and cycles through three regimes: the benchmark domain
(r in [-5, 5]^2, t_r in [1, 30]); hands starting within 1.6 of the object (overlap and
grazing contacts); and out-of-domain points (|r| up to 8, t_r in [-12, 1.5], where
n = int(10 t_r) <= 0 makes the original push through all its steps). Half the episodes
get N(0, 0.1^2) velocity noise, as the original draws it.
"""
import sys

import numpy as np

count, seed = int(sys.argv[1]), int(sys.argv[2])
rng = np.random.default_rng(seed)
for i in range(count):
    mode = 3 if i % 2 == 0 else 4
    regime = (i // 2) % 3
    if regime == 0:
        rx, ry = map(float, rng.uniform(-5, 5, 2))
        tr = float(rng.uniform(1, 30))
    elif regime == 1:
        rho, phi = rng.uniform(0.05, 1.6), rng.uniform(0, 2 * np.pi)
        rx, ry = float(rho * np.cos(phi)), float(rho * np.sin(phi))
        tr = float(rng.uniform(1, 30))
    else:
        rx, ry = map(float, rng.uniform(-8, 8, 2))
        tr = float(rng.uniform(-12, 1.5))
    theta = float(rng.uniform(0, 2 * np.pi))
    nx, ny = map(float, rng.normal(0, 0.1, 2)) if rng.uniform() < 0.5 else (0.0, 0.0)
    print(f"{mode} {rx!r} {ry!r} {tr!r} {theta!r} {nx!r} {ny!r}")
