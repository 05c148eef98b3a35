"""``sphere-mesh``: build a sphere configuration and its gmsh mesh from the command line.

Examples (lengths in units of the sphere radius a)::

    sphere-mesh lattice --kind sc --phi 0.216 -o case/
    sphere-mesh tube --a-over-R 0.5 --length 20 -o case/
    sphere-mesh random --phi 0.2 --ns 24 --seed 3 --h-sphere 0.25 --h-bulk 0.8 -o case/
    sphere-mesh duct --phi 0.2 --seed 1 --exclude-wall -o case/
    sphere-mesh csv spheres.csv --box-min 0 0 0 --box-max 8 8 8 -o case/

Each run writes ``<out>/<name>.msh`` and ``<out>/<name>.json``; on bad input it prints
``error: ...`` and exits with status 2, leaving nothing behind.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import spheres
from vesuspend.provenance import atomic_write_json, provenance

DEFAULT_H_SPHERE = 0.2
DEFAULT_H_BULK = 0.8


def _configuration(args) -> spheres.SphereConfiguration:
    if args.command == "lattice":
        return spheres.lattice(args.kind, args.phi, gap=args.gap)
    if args.command == "tube":
        return spheres.tube(args.a_over_R, args.length)
    if args.command == "random":
        return spheres.random_periodic(args.phi, args.ns, box=args.box, seed=args.seed, gap=args.gap,
                                       face_clearance=args.face_clearance)
    if args.command == "duct":
        return spheres.duct(args.phi, args.ns, seed=args.seed, H=args.H, L=args.L, TL=args.TL,
                            exclude_wall=args.exclude_wall, gap=args.gap, face_clearance=args.face_clearance)
    periodic = () if args.periodic == "none" else tuple(args.periodic)
    return spheres.read_csv(args.file, args.box_min, args.box_max, periodic, gap=args.gap,
                            face_clearance=args.face_clearance)


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-o", "--out-dir", default=".", help="output folder (created; default: current folder)")
    common.add_argument("--name", help="file stem of the .msh/.json (default: the configuration kind)")
    common.add_argument("--h-sphere", type=float, default=DEFAULT_H_SPHERE,
                        help=f"element size on sphere surfaces, units of a, in (0, 1] (default {DEFAULT_H_SPHERE}: "
                             "surface area within 1%% of 4 pi a^2)")
    common.add_argument("--h-bulk", type=float, default=DEFAULT_H_BULK,
                        help=f"element size far from the spheres, units of a, >= h-sphere (default {DEFAULT_H_BULK})")
    common.add_argument("--growth", type=float, default=0.5,
                        help="increase of the element size per unit distance from a sphere surface (default 0.5)")
    common.add_argument("--geometry-only", action="store_true",
                        help="write only the configuration JSON (no gmsh mesh)")
    common.add_argument("-v", "--verbose", action="store_true", help="print gmsh's progress")
    spacing = argparse.ArgumentParser(add_help=False)
    spacing.add_argument("--gap", type=float, default=spheres.DEFAULT_GAP,
                         help=f"minimum surface-to-surface gap between spheres, images included, units of a, >= 0 "
                              f"(default {spheres.DEFAULT_GAP})")
    spacing.add_argument("--face-clearance", type=float, default=spheres.DEFAULT_FACE_CLEARANCE,
                         help="minimum distance, units of a, between a sphere surface and a box face, edge or corner "
                              f"it nearly touches (default {spheres.DEFAULT_FACE_CLEARANCE})")

    parser = argparse.ArgumentParser(prog="sphere-mesh", description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("lattice", parents=[common], help="periodic unit cell of a cubic lattice")
    p.add_argument("--kind", choices=("sc", "bcc", "fcc"), default="sc",
                   help="simple cubic (one sphere at the cell centre), body- or face-centred cubic")
    p.add_argument("--phi", type=float, required=True,
                   help="solid fraction, in (0, phi_max): 0.5236 sc, 0.6802 bcc, 0.7405 fcc (less with the gap)")
    p.add_argument("--gap", type=float, default=spheres.DEFAULT_GAP,
                   help="minimum gap between neighbouring spheres, units of a (default %(default)s)")

    p = sub.add_parser("tube", parents=[common], help="one sphere on the axis of a cylindrical tube (axis x)")
    p.add_argument("--a-over-R", type=float, required=True, help="sphere-to-tube radius ratio, in (0, 1)")
    p.add_argument("--length", type=float, required=True,
                   help="tube length, units of a, > 2 (inlet x = 0, outlet x = length, sphere at the middle)")

    p = sub.add_parser("random", parents=[common, spacing],
                       help="fully periodic random array (random sequential addition)")
    p.add_argument("--phi", type=float, required=True,
                   help="solid fraction, in (0, 0.3] counted with radius a + gap/2")
    size = p.add_mutually_exclusive_group(required=True)
    size.add_argument("--ns", type=int, help="number of spheres, >= 1 (the cubic box is sized for phi)")
    size.add_argument("--box", type=float, nargs=3, metavar=("LX", "LY", "LZ"),
                      help="box side lengths, units of a (ns is chosen closest to phi)")
    p.add_argument("--seed", type=int, required=True, help="seed of the random generator (recorded)")

    p = sub.add_parser("duct", parents=[common, spacing],
                       help="the seed's duct: square section, periodic lateral faces, spheres in a central section")
    p.add_argument("--phi", type=float, required=True, help="solid fraction in the sphere section, in (0, 0.3)")
    p.add_argument("--ns", type=int, help="number of spheres (default: closest to phi in L H^2)")
    p.add_argument("--seed", type=int, required=True, help="seed of the random generator (recorded)")
    p.add_argument("--H", type=float, default=8.0, help="cross-section side, units of a (default 8)")
    p.add_argument("--L", type=float, default=40.0, help="length of the sphere section, units of a (default 40)")
    p.add_argument("--TL", type=float, default=200.0, help="total duct length, units of a, >= L (default 200)")
    p.add_argument("--exclude-wall", action="store_true",
                   help="keep sphere centroids at least one radius from the lateral faces (seed Appendix A)")

    p = sub.add_parser("csv", parents=[common, spacing], help="a user's list of spheres (CSV header x,y,z,r)")
    p.add_argument("file", help="CSV file with columns x, y, z, r (units of a)")
    p.add_argument("--box-min", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"), help="box corner")
    p.add_argument("--box-max", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"), help="opposite corner")
    p.add_argument("--periodic", default="xyz", choices=("xyz", "yz", "none"),
                   help="periodic axes (default xyz)")
    return parser


def _progress(message: str) -> None:
    print(f"sphere-mesh: {message}", file=sys.stderr, flush=True)


def main(argv=None) -> int:
    """Entry point of ``sphere-mesh`` (also ``fem-dns mesh``). Returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        config = _configuration(args)
        if args.geometry_only:
            path = Path(args.out_dir) / f"{args.name or config.kind}.json"
            atomic_write_json(path, {**config.to_record(), "provenance": provenance(stage="meshes")})
            print(f"wrote {path}: {config.ns} spheres, phi = {config.phi_nominal:.4f}")
            return 0
        from .mesher import build_mesh  # gmsh only when a mesh is made

        result = build_mesh(config, args.h_sphere, args.h_bulk, args.out_dir, args.name, growth=args.growth,
                            verbose=args.verbose, progress=_progress)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    r = result.record
    print(f"wrote {result.msh_path} and {result.json_path.name}: {r['ns']} spheres, {r['n_tetrahedra']} tetrahedra, "
          f"phi nominal {r['phi_nominal']:.4f} mesh {r['phi_mesh']:.4f}, max sphere-area error "
          f"{100 * r['sphere_area_rel_error_max']:.2f}%, min quality {r['quality']['min']:.3f}, "
          f"{r['wall_time_s']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
