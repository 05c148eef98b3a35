"""A compact sparsity pattern for the monolithic Oldroyd-B Jacobian (periodic box or not).

dolfinx and dolfinx_mpc couple every dof of a cell to every other dof of the cell, whatever the
form. On the mixed (u, p, G, Psi) space (94 dofs a cell) most of those pairs are zero for every
state: G_ij couples only to u_i and to itself, p to no G or Psi, and a slave dof of the periodic
constraint to nothing (its couplings are moved to its master). On the phi = 0.2 array at h_sphere
0.4 (48k unknowns) dolfinx_mpc's pattern stores 16.5M entries of which 4.8M are nonzero at a
random state. Building that pattern also costs a transient of about 6.5 kB an unknown (the
per-cell insertion of 94 x 94 pairs before they are sorted), more than the matrix itself, which
set the peak memory of the solver (benchmarks/oldroyd_memory.md).

Here the pattern is built from which field components the form couples (a 19 x 19 table,
read off the element kernel at random coefficient values on sampled cells, so it follows the
form as it is written) and the cell-dof incidence with slaves replaced by their masters, as
sparse products per row component (scipy). The matrix keeps the diagonal of every row (slave
rows get dolfinx_mpc's 1, Dirichlet rows their diagonal value) and drops, without error, the
zero values that assembly adds outside the pattern (``MAT_NEW_NONZERO_LOCATIONS`` false).
On the same array: 132 entries a row instead of 345. One rank only (``compact_matrix``).
"""
from __future__ import annotations

import cffi
import numpy as np
import scipy.sparse as sp
from dolfinx import cpp as _cpp
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

_ffi = cffi.FFI()


def dof_components(W) -> np.ndarray:
    """Index of the scalar field component (0 ... n-1 over the sub-spaces of the mixed space
    ``W``, e.g. u_x u_y u_z p G_00 ... Psi_5) of every local dof of W (ghosts included)."""
    imap = W.dofmap.index_map
    out = np.full((imap.size_local + imap.num_ghosts) * W.dofmap.index_map_bs, -1, dtype=np.int32)
    offset = 0
    for i in range(W.num_sub_spaces):
        V, parent = W.sub(i).collapse()
        bs = V.dofmap.index_map_bs
        out[np.asarray(parent)] = offset + np.arange(len(parent)) % bs
        offset += bs
    return out


def component_coupling(form, W, n_cells: int = 48, seed: int = 0) -> np.ndarray | None:
    """Which field components the bilinear ``form`` couples: ``table[a, b]`` is True if some
    element matrix, at random coefficient and constant values in [0.5, 1.5) on ``n_cells``
    random cells (``seed``), has a nonzero (or non-finite) entry in a row of component a and a
    column of component b, on any rank (collective). None if the form is not a single cell
    integral (not handled here).
    """
    if set(form.integral_types) != {fem.IntegralType.cell} or len(form.integral_ids(fem.IntegralType.cell)) != 1:
        return None
    ufcx = form.ufcx_form
    kernel = ufcx.integrals(0)[0].tabulate_tensor_float64  # 0: ufcx_integral_type cell
    mesh = W.mesh
    n_owned = mesh.topology.index_map(mesh.topology.dim).size_local
    rng = np.random.default_rng(seed)
    coefficients = _cpp.fem.pack_coefficients(form)[(fem.IntegralType.cell, -1)]
    constants = rng.uniform(0.5, 1.5, _cpp.fem.pack_constants(form).size)
    comp = dof_components(W)
    n_comp = int(comp.max()) + 1
    table = np.zeros((n_comp, n_comp), dtype=bool)
    for cell in rng.choice(n_owned, size=min(n_cells, n_owned), replace=False):
        dofs = W.dofmap.cell_dofs(cell)
        A = np.zeros((len(dofs), len(dofs)))
        w = rng.uniform(0.5, 1.5, coefficients.shape[1]) if coefficients.size else np.zeros(1)
        x = np.ascontiguousarray(mesh.geometry.x[mesh.geometry.dofmap.links(cell)], dtype=np.float64)
        kernel(_ffi.cast("double *", A.ctypes.data), _ffi.cast("double *", w.ctypes.data),
               _ffi.cast("double *", constants.ctypes.data), _ffi.cast("double *", x.ctypes.data),
               _ffi.NULL, _ffi.NULL)
        rows, cols = np.nonzero(A != 0)  # NaN != 0: a non-finite entry counts as a coupling
        table[comp[dofs[rows]], comp[dofs[cols]]] = True
    return np.logical_or.reduce(mesh.comm.allgather(table))  # one table on every rank


def compact_matrix(form, W, table, mpc=None) -> PETSc.Mat | None:
    """An AIJ matrix for the bilinear ``form`` on ``W`` (or on the constrained space of
    ``mpc``) holding only the pairs whose components ``table`` couples (slaves replaced by their
    masters) and every diagonal, with the local-to-global map dolfinx assembles through. One
    rank only: None when the mesh is distributed, a slave has more than one master or the space
    is blocked (then use dolfinx's own)."""
    V = W if mpc is None else mpc.function_space
    comm = V.mesh.comm
    imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    n = imap.size_local * bs
    offsets = mpc.masters.offsets if mpc is not None else np.zeros(n + 1, dtype=np.int32)
    counts = np.diff(offsets)
    # on 2 ranks the pattern below missed entries that dolfinx_mpc assembles (a few % of them, in
    # rows coupled across the partition; cause not found): parallel runs keep dolfinx_mpc's own
    if comm.size > 1 or bs != 1 or counts.max(initial=0) > 1 or len(counts) != n:
        return None
    # each dof's representative: itself, or its master for a slave
    rep = np.arange(n, dtype=np.int32)
    slaves = np.flatnonzero(counts == 1)
    rep[slaves] = mpc.masters.array[offsets[slaves]] if mpc is not None else slaves
    comp = dof_components(W)
    n_cells = V.mesh.topology.index_map(V.mesh.topology.dim).size_local
    cells = V.dofmap.list.array.reshape(-1, V.dofmap.dof_layout.num_dofs)[:n_cells]
    cell_rep = rep[cells]
    # cell-dof incidence C (a slave counts at its master): the pattern is C^T C masked by table,
    # one row component at a time (a list of all pairs took 50 bytes an entry, 4x the matrix);
    # each block keeps only its column indices (4 bytes an entry) until the CSR is filled
    C = sp.csr_matrix((np.ones(cell_rep.size, dtype=np.int16),
                       (np.repeat(np.arange(n_cells), cells.shape[1]), cell_rep.ravel())),
                      shape=(n_cells, n))
    CT = C.T.tocsr()
    indptr = np.zeros(n + 1, dtype=np.int64)
    blocks = []
    for a in range(table.shape[0]):
        rows = np.flatnonzero(comp == a)
        allowed = table[a].copy()
        allowed[a] = True  # every diagonal (slave and Dirichlet rows hold only theirs)
        cols = np.flatnonzero(allowed[comp])
        diagonal = sp.csr_matrix((np.ones(len(rows), dtype=np.int16),
                                  (np.arange(len(rows)), np.searchsorted(cols, rows))),
                                 shape=(len(rows), len(cols)))
        block = CT[rows] @ C[:, cols] + diagonal
        block.sort_indices()
        indptr[rows + 1] = np.diff(block.indptr)
        blocks.append((rows, block.indptr, cols[block.indices].astype(np.int32)))
        del block
    del C, CT
    np.cumsum(indptr, out=indptr)
    indices = np.empty(indptr[-1], dtype=np.int32)
    while blocks:
        rows, block_indptr, block_cols = blocks.pop()
        shift = indptr[rows] - block_indptr[:-1]
        indices[np.repeat(shift, np.diff(block_indptr)) + np.arange(len(block_cols))] = block_cols
    A = PETSc.Mat().create(comm)
    A.setSizes(((n, n), (n, n)))
    A.setType(PETSc.Mat.Type.AIJ)
    A.setPreallocationCSR((indptr.astype(PETSc.IntType), indices.astype(PETSc.IntType, copy=False)))
    del indptr, indices
    to_global = imap.local_to_global(np.arange(n, dtype=np.int32))
    lgmap = PETSc.LGMap().create(to_global.astype(PETSc.IntType), bsize=1, comm=comm)
    A.setLGMap(lgmap, lgmap)
    # assembly writes whole 94 x 94 cell blocks: the pairs outside the pattern are exact zeros
    A.setOption(PETSc.Mat.Option.NEW_NONZERO_LOCATIONS, False)
    return A


def stored_entries(A) -> int:
    """Entries the matrix stores, summed over ranks."""
    return int(A.getComm().tompi4py().allreduce(int(A.getInfo(PETSc.Mat.InfoType.LOCAL)["nz_allocated"]),
                                                 op=MPI.SUM))
