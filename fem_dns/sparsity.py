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
On the same array: 132 entries a row instead of 345. On N ranks each rank builds the rows of
its own cells and sends its ghosts' rows to their owners: the same pattern as on one rank.
"""
from __future__ import annotations

import cffi
import numpy as np
import scipy.sparse as sp
from dolfinx import cpp as _cpp
from dolfinx import fem, la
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
    masters) and every diagonal, with the local-to-global map dolfinx assembles through, on any
    number of ranks (collective). None when a slave has more than one master or one of another
    component, or the space is blocked (then use dolfinx's own).

    Each rank builds the rows of the dofs of its own cells, ghosts included (the cells dolfinx
    and dolfinx_mpc assemble), and sends its ghosts' rows to their owners, one row component at
    a time, so that only one component's rows are held twice.
    """
    V = W if mpc is None else mpc.function_space
    comm = V.mesh.comm
    imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    if bs != 1:
        return None
    n_owned, n_local = imap.size_local, imap.size_local + imap.num_ghosts
    # every local dof's component from its owner: the constrained space's ghosts include masters
    # owned elsewhere that W's map has not (with no component there, on 2 ranks about 15% of the
    # assembled entries, all in rows or columns of such masters, fell outside the pattern)
    owner_comp = la.vector(imap)  # float64 (dolfinx's vectors have no integer type): exact here
    owner_comp.array[:n_owned] = dof_components(W)[:n_owned]
    owner_comp.scatter_forward()
    comp = owner_comp.array.astype(np.int32)
    del owner_comp
    # each dof's representative: itself, or its master for a slave (masters: V's local numbering,
    # listed for W's local dofs)
    rep = np.arange(n_local, dtype=np.int32)
    if mpc is not None:
        offsets = mpc.masters.offsets
        counts = np.diff(offsets)
        slaves = np.flatnonzero(counts == 1)
        rep[slaves] = mpc.masters.array[offsets[slaves]]
        # the rows and columns of a slave move to its master: the same component, or no compact pattern
        simple = counts.max(initial=0) <= 1 and np.array_equal(comp[rep[slaves]], comp[slaves])
        if not comm.allreduce(bool(simple), op=MPI.LAND):
            return None
    to_global = imap.local_to_global(np.arange(n_local, dtype=np.int32)).astype(PETSc.IntType)
    owners = np.asarray(imap.owners)
    first_row = imap.local_range[0]
    N = imap.size_global
    n_cells = V.mesh.topology.index_map(V.mesh.topology.dim).size_local
    cells = V.dofmap.list.array.reshape(-1, V.dofmap.dof_layout.num_dofs)[:n_cells]
    cell_rep = rep[cells]
    # cell-dof incidence C (a slave counts at its master): the pattern is C^T C masked by table,
    # one row component at a time (a list of all pairs took 50 bytes an entry, 4x the matrix);
    # each block keeps only its global column indices (4 bytes an entry) until the CSR is filled
    C = sp.csr_matrix((np.ones(cell_rep.size, dtype=np.int16),
                       (np.repeat(np.arange(n_cells), cells.shape[1]), cell_rep.ravel())),
                      shape=(n_cells, n_local))
    del cell_rep
    CT = C.T.tocsr()
    indptr = np.zeros(n_owned + 1, dtype=np.int64)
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
        block = sp.csr_matrix((block.data, to_global[cols][block.indices], block.indptr),
                              shape=(len(rows), N))
        if comm.size > 1:
            mine = np.searchsorted(rows, n_owned)  # rows are sorted and owned dofs come first
            block = block[:mine] + _received_rows(comm, block[mine:], rows[mine:], rows[:mine], owners,
                                                  to_global, first_row, n_owned)
            rows = rows[:mine]
        block.sort_indices()
        indptr[rows + 1] = np.diff(block.indptr)
        blocks.append((rows, block.indptr, block.indices.astype(PETSc.IntType, copy=False)))
        del block
    del C, CT
    np.cumsum(indptr, out=indptr)
    indices = np.empty(indptr[-1], dtype=PETSc.IntType)
    while blocks:
        rows, block_indptr, block_cols = blocks.pop()
        shift = indptr[rows] - block_indptr[:-1]
        indices[np.repeat(shift, np.diff(block_indptr)) + np.arange(len(block_cols))] = block_cols
    A = PETSc.Mat().create(comm)
    A.setSizes(((n_owned, N), (n_owned, N)))
    A.setType(PETSc.Mat.Type.AIJ)
    A.setPreallocationCSR((indptr.astype(PETSc.IntType), indices))
    del indptr, indices
    lgmap = PETSc.LGMap().create(to_global, bsize=1, comm=comm)
    A.setLGMap(lgmap, lgmap)
    # assembly writes whole 94 x 94 cell blocks: the pairs outside the pattern are exact zeros,
    # dropped; and zeros added are skipped before PETSc stashes a ghost row's values for its owner
    # (otherwise the stash holds whole cell rows: +235 MB at the first assembly instead of +28 MB
    # on 2 ranks, array at h 0.4, 47.8k unknowns)
    A.setOption(PETSc.Mat.Option.NEW_NONZERO_LOCATIONS, False)
    A.setOption(PETSc.Mat.Option.IGNORE_ZERO_ENTRIES, True)
    return A


def _received_rows(comm, ghost_block, ghost_rows, owned_rows, owners, to_global, first_row, n_owned):
    """The pattern rows that other ranks built for this rank's ``owned_rows`` (local, one
    component), as a CSR block over them with global columns, after sending the rows of this
    rank's ghosts (``ghost_block``, local ``ghost_rows``) to their owners (collective)."""
    coo = ghost_block.tocoo()
    owner = owners[ghost_rows[coo.row] - n_owned]
    order = np.argsort(owner, kind="stable")
    split = np.searchsorted(owner[order], np.arange(1, comm.size))
    sent = zip(np.split(to_global[ghost_rows][coo.row][order], split), np.split(coo.col[order], split))
    received = comm.alltoall(list(sent))
    rows = np.concatenate([r for r, _ in received]) - first_row
    cols = np.concatenate([c for _, c in received])
    # a ghost's component is its owner's: the rows received are among owned_rows
    return sp.csr_matrix((np.ones(len(rows), dtype=np.int16), (np.searchsorted(owned_rows, rows), cols)),
                         shape=(len(owned_rows), ghost_block.shape[1]))


def stored_entries(A) -> int:
    """Entries the matrix stores, summed over ranks."""
    return int(A.getComm().tompi4py().allreduce(int(A.getInfo(PETSc.Mat.InfoType.LOCAL)["nz_allocated"]),
                                                 op=MPI.SUM))
