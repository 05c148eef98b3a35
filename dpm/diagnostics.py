"""What is measured from a settling state (no solving, no writing): porosity maps, bed heights, counts.

Axes of the channel scene: x along the flow, y across the width W, z up (gravity -z) across the
height H. All lengths in m.

- :func:`porosity_xz`: eps_f(x, z), the cell porosity averaged over y (seed Fig. 11).
- :func:`section_porosity`: eps_bar(z) at x, averaged over ``[x - H/2, x + H/2]`` and y (seed Eq. 20).
- :func:`crossing_height`: the height where eps_bar first rises through a level, going up from
  the bottom: the flowing bed height h (level 1 - phi_i) and the settled bed height h0 (level 0.5).
- :func:`annulus_bed`: the annulus's bed height above the outer wall's bottom and its packing,
  from the particles themselves (the grid is too coarse for a bed a few cells high).
"""
from __future__ import annotations

import numpy as np

from dpm.grid import Grid


def porosity_xz(grid: Grid, porosity: np.ndarray) -> np.ndarray:
    """eps_f(x, z), shape (nx, nz): the cell-centred porosity averaged over y."""
    return porosity.reshape(grid.shape).mean(axis=1)


def section_porosity(grid: Grid, porosity: np.ndarray, x: float, length: float) -> np.ndarray:
    """eps_bar(z) (nz,) over the cells whose centres lie in ``[x - length/2, x + length/2]`` (Eq. 20).

    Raises ValueError when the window holds no cell centre.
    """
    xc = grid.cell_centres(0)
    inside = np.abs(xc - x) <= 0.5 * length
    if not inside.any():
        raise ValueError(f"no cell centre within {length / 2} m of x = {x} m")
    return porosity.reshape(grid.shape)[inside].mean(axis=(0, 1))


def crossing_height(z: np.ndarray, eps_bar: np.ndarray, level: float) -> float:
    """Lowest height (m) at which eps_bar rises through ``level``, by linear interpolation between
    cell centres; the bottom z[0] if eps_bar starts above the level (no bed), nan if it never does."""
    above = eps_bar >= level
    if above[0]:
        return float(z[0] - 0.5 * (z[1] - z[0]))  # no bed: height zero at the bottom wall
    k = int(np.argmax(above))
    if not above[k]:
        return float("nan")
    t = (level - eps_bar[k - 1]) / (eps_bar[k] - eps_bar[k - 1])
    return float(z[k - 1] + t * (z[k] - z[k - 1]))


def bed_height_profile(grid: Grid, porosity: np.ndarray, level: float, window: float, stations=None):
    """Bed height (m above the bottom) along x at ``stations`` (default: every cell centre at least
    ``window / 2`` from the ends) where eps_bar crosses ``level``; returns (x, h)."""
    xc = grid.cell_centres(0)
    if stations is None:
        stations = xc[(xc - grid.origin[0] >= window / 2) & (grid.upper[0] - xc >= window / 2)]
        if not len(stations):
            stations = xc[len(xc) // 2: len(xc) // 2 + 1]
    z = grid.cell_centres(2)
    bottom = grid.origin[2]
    heights = [crossing_height(z, section_porosity(grid, porosity, s, window), level) - bottom for s in stations]
    return np.asarray(stations, float), np.asarray(heights)


def particle_counts(state) -> dict:
    """Parcels present, initially, injected and removed, and the balance present - initial - injected +
    removed, which is zero when no parcel is created or lost anywhere else."""
    c = state.counters
    present = int(state.particles.n)
    return {"present": present, "initial": int(c["initial"]), "injected": int(c["injected"]),
            "removed": int(c["removed"]), "balance": present - int(c["initial"]) - int(c["injected"]) + int(c["removed"])}


def annulus_bed(x: np.ndarray, radius: np.ndarray, volume: np.ndarray, annulus: dict, length: float,
                band: float | None = None) -> dict:
    """Height and packing of the particle bed at the bottom of an annulus (seed section 5.2),
    measured from the outer wall's bottom z_b = centre_z - R_o up, gravity along -z.

    Definition. Parcels whose centre lies in the central band ``|y - centre_y| < band`` (y: the
    direction across both the axis and z) count whole, each as a sphere of its own radius carrying
    its parcel volume. The solid fraction phi(z) is their volume inside the slab
    ``[z - d, z + d]`` (d the largest diameter; exact spherical-cap integrals) over the fluid
    volume of that slab inside the band and the annulus (times ``length`` along the axis), at slab
    centres d/4 apart from z_b + d up to the inner wall. Two diameters smooth out the layering of
    a bed (a thinner slab between two layers of a loose lattice would read as the bed's top).
    With phi_peak the profile's maximum and h1 the first height where phi falls below
    phi_peak / 2, the bed's packing is phi_bed = (solid volume) / (fluid volume) of the band
    between z_b and z_b + h1; the bed height h is the first height (linearly interpolated between
    slab centres) where phi falls below phi_bed / 2. On a simple cubic lattice of touching spheres
    over a flat floor a slab two spacings thick holds two layers whatever its position, so phi is
    flat inside the bed and crosses phi_bed / 2 exactly at its top; over the annulus's curved floor
    the lattice loses sites next to the wall, phi_bed falls by 2-4% and h comes out within 0.1 d
    (tested, and within 0.2 d for a loose lattice of spacing 1.1 d).

    Parameters
    ----------
    x : (n, 3) m
        Parcel centres.
    radius, volume : (n,) m and m^3
        Sphere radius and parcel volume (weight times the sphere's volume).
    annulus : dict
        ``inner_radius``, ``outer_radius`` (m), ``centre`` (3,) m, ``axis`` (0 or 1).
    length : float, m
        Extent of the annulus along its axis (the band spans all of it).
    band : float, m, optional
        Half-width of the central band; default (R_o - R_i) / 5, where the outer wall lies within
        band^2 / (2 R_o) of its bottom (0.25 mm for the seed's annulus).

    Returns
    -------
    dict
        ``height_m`` (nan if the band holds no particle), ``packing``, ``band_m``, ``slab_m`` (2 d),
        ``z_m`` (slab centres above z_b) and ``profile`` (phi there).
    """
    ri, ro = float(annulus["inner_radius"]), float(annulus["outer_radius"])
    axis, centre = int(annulus["axis"]), np.asarray(annulus["centre"], float)
    if axis == 2:
        raise ValueError("annulus bed height needs gravity across the axis: annulus.axis must be 0 or 1")
    across = 1 - axis                       # the horizontal direction across the axis
    band = (ro - ri) / 5 if band is None else float(band)
    inside = np.abs(x[:, across] - centre[across]) < band
    zc, r, vol = x[inside, 2] - (centre[2] - ro), np.asarray(radius)[inside], np.asarray(volume)[inside]
    d = 2 * float(np.max(radius)) if len(radius) else 0.0
    empty = {"height_m": float("nan"), "packing": 0.0, "band_m": band, "slab_m": 2 * d, "z_m": [], "profile": []}
    if not len(zc):
        return empty
    gap = ro - ri
    edges = np.arange(0.0, gap + 1e-12 * gap, d / 4)         # slab edges; slab k spans edges k..k+8
    solid = _volume_below(zc, r, vol, edges)
    fluid = _band_area_below(edges, ri, ro, band) * length
    z = edges[4:-4]
    phi = (solid[8:] - solid[:-8]) / (fluid[8:] - fluid[:-8])
    h1 = _falls_below(z, phi, 0.5 * phi.max())
    packing = float(np.interp(h1, edges, solid) / np.interp(h1, edges, fluid))
    height = _falls_below(z, phi, 0.5 * packing)
    return {"height_m": height, "packing": packing, "band_m": band, "slab_m": 2 * d, "z_m": z.tolist(),
            "profile": phi.tolist()}


def _volume_below(zc, r, volume, heights):
    """Sum over spheres (centres zc, radii r, volumes ``volume``) of the part of each below each
    height, m^3."""
    out = np.empty(len(heights))
    for k, u in enumerate(heights):
        s = np.clip(u - zc, -r, r) / r                     # where the height cuts each sphere, in radii
        out[k] = np.sum(volume * (2 + 3 * s - s ** 3) / 4)   # cap fraction (1 + s)^2 (2 - s) / 4
    return out


def _band_area_below(heights, ri, ro, band, n=64):
    """Area (m^2) of the band |y| < band inside the annulus r_i <= r <= r_o, between the outer
    wall's bottom and each height (m above it, the first 0): midpoint rule, n points an interval."""
    def width(zz):                                  # zz: below the axis by ro - zz
        zabs = np.abs(ro - zz)
        outer = np.minimum(band, np.sqrt(np.clip(ro ** 2 - zabs ** 2, 0, None)))
        inner = np.minimum(band, np.sqrt(np.clip(ri ** 2 - zabs ** 2, 0, None)))
        return 2 * (outer - inner)
    steps = np.diff(heights)
    t = (np.arange(n) + 0.5) / n
    pieces = [np.mean(width(a + t * s)) * s for a, s in zip(heights[:-1], steps)]
    return np.concatenate([[0.0], np.cumsum(pieces)])


def _falls_below(z, phi, level):
    """First z (m, linear between samples) where phi, having been at or above ``level``, falls below it."""
    if not np.any(phi >= level):
        return float(z[0])
    start = int(np.argmax(phi >= level))
    below = np.nonzero(phi[start:] < level)[0]
    if not len(below):
        return float(z[-1])
    k = start + int(below[0])
    t = (phi[k - 1] - level) / (phi[k - 1] - phi[k])
    return float(z[k - 1] + t * (z[k] - z[k - 1]))
