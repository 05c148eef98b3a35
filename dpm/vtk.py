"""ParaView output: the particles and the grid fields as VTK XML files, with a time series.

At every output step ``OUT/vtk/particles_NNNNNN.vtp`` (PolyData: one vertex per parcel with its
velocity, diameter, id and weight) and ``OUT/vtk/grid_NNNNNN.vtr`` (RectilinearGrid on the cell
faces: porosity, pressure, the fluid velocity at the cell centres and, where it is solved, the
polymer stress, all as cell data), and ``OUT/particles.pvd`` and ``OUT/grid.pvd`` listing them
with their times, rewritten after each step (atomically), so that a killed run leaves series that
open. SI units throughout. ASCII data: no dependency beyond numpy, read by ParaView and pyvista.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from vesuspend.provenance import atomic_write_text


def _array(name: str, values: np.ndarray, components: int = 1) -> str:
    """One ASCII Float64 DataArray of ``values`` (flattened), ``components`` per tuple."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    text = " ".join(np.char.mod("%.9g", values))
    return (f'<DataArray type="Float64" Name="{name}" NumberOfComponents="{components}" format="ascii">'
            f"{text}</DataArray>")


def particles_vtp(x, v, d, ids, weight) -> str:
    """PolyData of n parcels: positions x (n, 3) m, velocity v (n, 3) m/s, diameter d (n,) m,
    id and weight (particles per parcel)."""
    n = len(x)
    return ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">'
            f'<PolyData><Piece NumberOfPoints="{n}" NumberOfVerts="{n}">'
            f'<Points>{_array("position", x, 3)}</Points>'
            f'<PointData>{_array("velocity", v, 3)}{_array("diameter", d)}{_array("id", ids)}'
            f'{_array("weight", weight)}</PointData>'
            '<Verts><DataArray type="Int64" Name="connectivity" format="ascii">'
            f'{" ".join(map(str, range(n)))}</DataArray>'
            '<DataArray type="Int64" Name="offsets" format="ascii">'
            f'{" ".join(map(str, range(1, n + 1)))}</DataArray></Verts>'
            "</Piece></PolyData></VTKFile>\n")


def grid_vtr(grid, cell_fields: dict) -> str:
    """RectilinearGrid on the faces of ``grid`` with ``cell_fields`` {name: (n_cells, k) array,
    x-fastest as VTK orders cells, or (nx, ny, nz[, k]) array}."""
    nx, ny, nz = grid.shape
    arrays = []
    for name, values in cell_fields.items():
        values = np.asarray(values, float)
        k = values.shape[3] if values.ndim == 4 else 1
        ordered = values.reshape(nx, ny, nz, k).transpose(2, 1, 0, 3)    # VTK: x varies fastest
        arrays.append(_array(name, ordered, k))
    extent = f"0 {nx} 0 {ny} 0 {nz}"
    coordinates = "".join(_array(a, grid.face_coordinates(i)) for i, a in enumerate("xyz"))
    return ('<?xml version="1.0"?>\n<VTKFile type="RectilinearGrid" version="0.1" byte_order="LittleEndian">'
            f'<RectilinearGrid WholeExtent="{extent}"><Piece Extent="{extent}">'
            f'<CellData>{"".join(arrays)}</CellData><Coordinates>{coordinates}</Coordinates>'
            "</Piece></RectilinearGrid></VTKFile>\n")


def collection(entries) -> str:
    """A .pvd time series of (time s, relative file path)."""
    rows = "".join(f'<DataSet timestep="{t:.9g}" part="0" file="{path}"/>' for t, path in entries)
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">'
            f"<Collection>{rows}</Collection></VTKFile>\n")


class VTKSeries:
    """Writes one particles and one grid file per call, and keeps both .pvd series current."""

    def __init__(self, out: Path, problem):
        self.out, self.problem = Path(out), problem
        self.entries = []       # (time, (particles file, grid file)); a resumed run reads them back
        if (self.out / "particles.pvd").is_file() and (self.out / "grid.pvd").is_file():
            import xml.etree.ElementTree as ET
            files = [[(float(d.get("timestep")), d.get("file")) for d in ET.parse(self.out / s).iter("DataSet")]
                     for s in ("particles.pvd", "grid.pvd")]
            self.entries = [(t, (a, b)) for (t, a), (_, b) in zip(*files)]

    def cell_fields(self, fluid) -> dict:
        """Porosity, pressure (Pa), U_f at the cell centres (m/s) and tau_p (Pa; xx, yy, zz, xy, xz,
        yz) where solved."""
        shape = self.problem.fluid.grid.shape
        u = [0.5 * (np.take(f, range(1, f.shape[a]), axis=a) + np.take(f, range(f.shape[a] - 1), axis=a))
             for a, f in enumerate(fluid.velocity_on_grid(self.problem.fluid))]
        fields = {"porosity": fluid.porosity.reshape(shape), "pressure": fluid.pressure.reshape(shape),
                  "velocity": np.stack(u, axis=-1)}
        if fluid.polymer_stress is not None:
            fields["polymer_stress"] = fluid.polymer_stress.reshape(shape + (6,))
        return fields

    def __call__(self, state) -> None:
        p, step = state.particles, state.step
        names = (f"vtk/particles_{step:06d}.vtp", f"vtk/grid_{step:06d}.vtr")
        atomic_write_text(self.out / names[0], particles_vtp(p.x, p.v, p.d, p.ids, p.weight))
        atomic_write_text(self.out / names[1], grid_vtr(self.problem.fluid.grid, self.cell_fields(state.fluid)))
        self.entries = [e for e in self.entries if e[0] < state.time] + [(state.time, names)]
        for i, series in enumerate(("particles.pvd", "grid.pvd")):
            atomic_write_text(self.out / series, collection((t, n[i]) for t, n in self.entries))
