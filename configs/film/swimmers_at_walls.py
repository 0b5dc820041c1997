"""Where a film's swimmers are and where they point (docs/film.md, "First measurements").

    python configs/film/swimmers_at_walls.py RUN.h5 [--species squirmer] [--after 0.5] [--near 1.05]

Prints ⟨|p_z|⟩ (0.5 for random orientations) at the first, a quarter, half and last frames,
and the share of swimmer-frames after --after (in the file's time unit) with the centre
within --near radii of a wall, with the median and least height h/a.
"""

from __future__ import annotations

import argparse

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

import h5py
import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("--species", default="squirmer")
    ap.add_argument("--after", type=float, default=0.5)
    ap.add_argument("--near", type=float, default=1.05)
    a = ap.parse_args()
    with h5py.File(a.run, "r") as f:
        Lz = float(f["parameters"].attrs["box"][2])
        scene = tomllib.loads(f["parameters/scene"][()].decode())
        g = f[f"particles/{a.species}"]
        p = g["orientation/value"][:]
        z = g["position/value"][:, :, 2]
        t = g["position/time"][:]
    if scene["domain"].get("walls") != "stress-free":
        raise SystemExit(f"{a.run}: not a film (domain.walls)")
    radius = next(s["radius"] for s in scene["species"] if s["name"] == a.species)
    for k in (0, len(t) // 4, len(t) // 2, len(t) - 1):
        print(f"t = {t[k]:.3g}: <|p_z|> = {np.abs(p[k, :, 2]).mean():.3f}")
    h = np.minimum(z, Lz - z)[t > a.after] / radius
    print(
        f"after t = {a.after:g}: {100 * (h < a.near).mean():.1f} % within {a.near:g} a of a wall; "
        f"median h = {np.median(h):.3f} a, least {h.min():.3f} a"
    )


if __name__ == "__main__":
    main()
