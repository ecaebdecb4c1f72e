"""The MPC's quadratic program in condensed (dense) and sparse form, solved with PIQP.

Decision variables are the forces of the legs in stance only, stage by stage (swing legs have no
variable, so their force is exactly zero). For a contact schedule with ``C`` stance (step, leg)
pairs, ordered step-major then FR, FL, RR, RL:

    min  sum_k 1/2 (x_k - r_k)^T W (x_k - r_k) + 1/2 alpha |u|^2        (k = 1..H)
    s.t. x_{k+1} = Ad x_k + Bd u_k,  x_0 given
         |f_x| <= mu f_z,  |f_y| <= mu f_z                    (friction pyramid, 4 rows a force)
         f_z in [f_min, f_max]                                (box bounds)

*Condensed*: the states are eliminated, ``x = Phi x_0 + Gamma u``, leaving ``3C`` variables,
``P = Gamma^T W Gamma + alpha I`` (dense) and ``c = Gamma^T W (Phi x_0 - r)``; only state rows
with a weight enter. (The MPC passes ``W = 2 Q``, so ``P = 2 Gamma^T Q Gamma + alpha I`` is
motion_imitation's Hessian.) *Sparse*: states and forces are both variables, ordered stage-wise
``(u_0, x_1, u_1, x_2, ..., u_{H-1}, x_H)`` (the block structure PIQP's multistage KKT solver
exploits), with the dynamics as equality constraints; states that neither carry a cost nor feed
one (p_x, p_y) and the constant -g are left out. The matrices keep a fixed sparsity pattern.

One PIQP solver per problem shape is set up on first use and afterwards only updated
(:func:`get_slot`); the cache is per process and not thread-safe.
"""

from __future__ import annotations

import collections
from dataclasses import dataclass

import numpy as np
import piqp
import scipy.sparse as sp

from kresl_warp.mpc.srb import GRAVITY, ad_pattern

_INF = np.inf


@dataclass(frozen=True)
class PIQPSettings:
    """PIQP settings. The Hessian's curvature ranges from alpha = 1e-5 (directions the dynamics do
    not see, e.g. feet squeezing against each other) up to ~1e-1, so in those flat directions the
    forces are fixed only by tiny objective differences: loose duality-gap tolerances stop early
    and move the forces. Measured on 200 random 4-leg states against a tight OSQP solve: PIQP's
    defaults (1e-8 / 1e-9) are off by up to 2.8e-4 (relative, max-norm); these by < 4e-6, at
    about one extra interior-point iteration (~16-17 in all)."""

    eps_abs: float = 1e-10
    eps_rel: float = 1e-11
    eps_duality_gap_abs: float = 1e-11
    eps_duality_gap_rel: float = 1e-11
    max_iter: int = 200
    num_threads: int = 1
    """PIQP threads; 1 is fastest for these small problems (CPU workers run in parallel anyway)."""
    preconditioner_reuse_on_update: bool = True
    """Keep each solver's Ruiz scaling from its first problem on updates (off: rescale every
    problem). Measured on 150 calls of 16 trot-schedule states (the eval's batch): 1.25 -> 1.03 ms
    per QP on one core, forces within 8.1e-7 (relative) of rescaling; the worst error against the
    independent reference QP of tests/test_mpc_qp.py stays 3.9e-7 either way."""
    sparse_kkt_solver: str = "sparse_multistage"
    """PIQP KKT backend for the sparse form (``sparse_ldlt`` or ``sparse_multistage``)."""


class Schedule:
    """A contact schedule over the horizon and the variable layout it induces.

    Attributes:
        mask: stance flags. Shape (H, 4), bool.
        col_stage, col_leg: step and leg of each stance force. Shape (C,).
        counts: number of stance legs at each step. Shape (H,).
    """

    def __init__(self, mask: np.ndarray):
        self.mask = np.asarray(mask, dtype=bool)
        self.col_stage, self.col_leg = np.nonzero(self.mask)
        self.counts = self.mask.sum(axis=1)
        self.num_forces = int(self.col_stage.size)
        self.first_legs = self.col_leg[self.col_stage == 0]
        """Legs in stance at step 0; their forces are the first ``3 * len`` variables."""


def condense(
    apow: np.ndarray,
    mpow: np.ndarray,
    x0: np.ndarray,
    ref: np.ndarray,
    weights: np.ndarray,
    alpha: float,
    sched: Schedule,
) -> tuple[np.ndarray, np.ndarray]:
    """Condensed Hessian and gradient for a batch of envs sharing one contact schedule.

    Args:
        apow: ``Ad^k``, k = 1..H. Shape (G, H, 13, 13).
        mpow: ``Ad^k Bd``, k = 0..H-1. Shape (G, H, 13, 12).
        x0: Shape (G, 13). ref: desired states at steps 1..H, Shape (G, H, 13).
        weights: diagonal of W. Shape (13,). alpha: force regularisation.
    Returns:
        ``P`` shape (G, 3C, 3C), ``c`` shape (G, 3C).
    """
    g, h = mpow.shape[:2]
    wi = np.flatnonzero(weights > 0)  # rows with zero weight do not enter the cost
    nw = wi.size
    mz = np.zeros((g, h + 1, nw, 4, 3))
    mz[:, :h] = mpow[:, :, wi, :].reshape(g, h, nw, 4, 3)
    k = np.arange(h)[:, None]
    lag = k - sched.col_stage[None, :]
    lag = np.where(lag >= 0, lag, h)  # index h is the zero block
    # advanced indices on axes 1 and 3 -> result (H, C, G, nw, 3)
    gam = mz[:, lag, :, sched.col_leg[None, :], :]
    gam = gam.transpose(2, 0, 3, 1, 4).reshape(g, h * nw, 3 * sched.num_forces)
    sq = np.tile(np.sqrt(weights[wi]), h)
    wgam = gam * sq[None, :, None]
    free = np.einsum("ghij,gj->ghi", apow[:, :, wi, :], x0)
    err = (free - ref[:, :, wi]).reshape(g, h * nw) * sq
    p = wgam.transpose(0, 2, 1) @ wgam
    idx = np.arange(p.shape[1])
    p[:, idx, idx] += alpha
    c = np.einsum("gki,gk->gi", wgam, err)
    return p, c


def _friction_entries(mu: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """COO entries of ``G u <= 0`` for the friction pyramid.

    Args:
        mu: friction coefficient of each stance force. Shape (C,).
        var: index of each force's f_x variable (f_y, f_z follow). Shape (C,).
    Returns:
        rows, cols, values (8 entries a force: rows f_x - mu f_z, -f_x - mu f_z, f_y - .., -f_y - ..).
    """
    c = mu.size
    base = 4 * np.arange(c)[:, None]
    rows = (base + np.array([0, 0, 1, 1, 2, 2, 3, 3])).ravel()
    cols = (var[:, None] + np.array([0, 2, 0, 2, 1, 2, 1, 2])).ravel()
    vals = np.empty((c, 8))
    vals[:, 0::2] = np.array([1.0, -1.0, 1.0, -1.0])
    vals[:, 1::2] = -mu[:, None]
    return rows, cols, vals.ravel()


def _box(num_forces: int, fz_lo: float, fz_hi: float) -> tuple[np.ndarray, np.ndarray]:
    lo = np.tile(np.array([-_INF, -_INF, fz_lo]), num_forces)
    hi = np.tile(np.array([_INF, _INF, fz_hi]), num_forces)
    return lo, hi


def _apply_settings(solver, settings: PIQPSettings, kkt: str | None = None) -> None:
    s = solver.settings
    s.eps_abs = settings.eps_abs
    s.eps_rel = settings.eps_rel
    s.eps_duality_gap_abs = settings.eps_duality_gap_abs
    s.eps_duality_gap_rel = settings.eps_duality_gap_rel
    s.check_duality_gap = True
    s.max_iter = settings.max_iter
    s.num_threads = settings.num_threads
    s.preconditioner_reuse_on_update = settings.preconditioner_reuse_on_update
    s.verbose = False
    if kkt is not None:
        s.kkt_solver = getattr(piqp.KKTSolver, kkt)


class _FixedCSC:
    """A CSC matrix with a fixed pattern (explicit zeros kept) whose values are set from a COO
    value vector in the order the pattern was declared."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
        order = sp.coo_matrix((np.arange(1, rows.size + 1, dtype=float), (rows, cols)), shape=shape).tocsc()
        order.sort_indices()
        self.perm = order.data.astype(np.int64) - 1
        self.matrix = sp.csc_matrix(
            (np.zeros(rows.size), order.indices.copy(), order.indptr.copy()), shape=shape
        )

    def set(self, coo_values: np.ndarray) -> sp.csc_matrix:
        self.matrix.data[:] = coo_values[self.perm]
        return self.matrix


class DenseSlot:
    """One PIQP dense solver for condensed problems with ``C`` stance forces."""

    form = "dense"

    def __init__(self, num_forces: int, settings: PIQPSettings):
        self.num_forces = num_forces
        self.settings = settings
        self.solver = piqp.DenseSolver()
        _apply_settings(self.solver, settings)
        self._ready = False
        self._mu = None
        self._fz = None
        nv = 3 * num_forces
        self._g = np.zeros((4 * num_forces, nv), order="F")
        self._h_u = np.zeros(4 * num_forces)
        self._g_rows, self._g_cols, _ = _friction_entries(np.zeros(num_forces), 3 * np.arange(num_forces))

    def solve(self, p: np.ndarray, c: np.ndarray, mu: np.ndarray, fz_lo: float, fz_hi: float):
        """Solve one problem. p: (3C, 3C) symmetric, c: (3C,), mu: (C,). Returns (x, status)."""
        upd = {}
        if self._mu is None or not np.array_equal(mu, self._mu):
            _, _, vals = _friction_entries(mu, 3 * np.arange(self.num_forces))
            self._g[self._g_rows, self._g_cols] = vals
            self._mu = mu.copy()
            upd["G"] = self._g
        if self._fz != (fz_lo, fz_hi):
            upd["x_l"], upd["x_u"] = _box(self.num_forces, fz_lo, fz_hi)
            self._fz = (fz_lo, fz_hi)
        pf = p.T  # symmetric: the transpose is an F-ordered view of the same matrix
        if not self._ready:
            self.solver.setup(P=pf, c=c, G=self._g, h_u=self._h_u, x_l=upd["x_l"], x_u=upd["x_u"])
            self._ready = True
        else:
            self.solver.update(P=pf, c=c, **upd)
        status = self.solver.solve()
        return self.solver.result.x, status


def sparse_states(weights: np.ndarray) -> np.ndarray:
    """States the sparse form keeps as variables: those with a cost and those they depend on
    through ``Ad``; the constant ``-g`` state is folded into the right-hand side. For the default
    weights this drops p_x, p_y and -g (10 of 13 states remain)."""
    pat = ad_pattern()
    rel = np.asarray(weights) > 0
    while True:
        grown = rel | pat[rel].any(axis=0)
        if np.array_equal(grown, rel):
            break
        rel = grown
    rel[GRAVITY] = False
    return np.flatnonzero(rel)


class SparseSlot:
    """One PIQP sparse solver for one per-step stance count pattern (fixed sparsity)."""

    form = "sparse"

    def __init__(self, counts: tuple[int, ...], weights: np.ndarray, alpha: float, settings: PIQPSettings):
        h = len(counts)
        self.counts = counts
        self.settings = settings
        self.keep = keep = sparse_states(weights)
        ns = keep.size
        nu = 3 * np.asarray(counts)
        # variable offsets, stage-wise (u_0, x_1, u_1, x_2, ...)
        self.u_off = np.zeros(h, dtype=np.int64)
        self.x_off = np.zeros(h, dtype=np.int64)  # offset of x_{k+1}
        o = 0
        for k in range(h):
            self.u_off[k] = o
            o += nu[k]
            self.x_off[k] = o
            o += ns
        self.nz = o
        self.num_forces = int(sum(counts))
        # force index -> variable index of its f_x
        self.force_var = np.concatenate(
            [self.u_off[k] + 3 * np.arange(counts[k]) for k in range(h)] + [np.zeros(0)]
        ).astype(np.int64)
        self._x_idx = (self.x_off[:, None] + np.arange(ns)).ravel()

        # cost: diagonal P (weights on states, alpha on forces), fixed
        pdiag = np.full(self.nz, alpha)
        self._w_x = np.asarray(weights, dtype=float)[keep]
        pdiag[self._x_idx] = np.tile(self._w_x, h)
        nzd = np.flatnonzero(pdiag > 0)
        self.p = sp.csc_matrix((pdiag[nzd], (nzd, nzd)), shape=(self.nz, self.nz))

        # equality: x_{k+1} - Ad x_k - Bd u_k = Ad[:, g] (-g)   (k >= 1);  x_1 - Bd u_0 = Ad x_0
        nrow = h * ns
        rows, cols = [], []
        eye = np.arange(ns)
        for k in range(h):
            rows.append(k * ns + eye)
            cols.append(self.x_off[k] + eye)
        pr, pc = np.nonzero(ad_pattern()[np.ix_(keep, keep)])
        self._ad_r, self._ad_c = keep[pr], keep[pc]
        for k in range(1, h):
            rows.append(k * ns + pr)
            cols.append(self.x_off[k - 1] + pc)
        br, bc = np.meshgrid(np.arange(ns), np.arange(3), indexing="ij")
        for k in range(h):
            for j in range(counts[k]):
                rows.append(k * ns + br.ravel())
                cols.append(self.u_off[k] + 3 * j + bc.ravel())
        self._a = _FixedCSC(np.concatenate(rows), np.concatenate(cols), (nrow, self.nz))
        self._n_eye = h * ns
        self._n_ad = (h - 1) * pr.size
        self._a_vals = np.empty(self._a.perm.size)
        self._a_vals[: self._n_eye] = 1.0
        self._b = np.zeros((h, ns))
        self._c = np.zeros(self.nz)

        gr, gc, _ = _friction_entries(np.zeros(self.num_forces), self.force_var)
        self._g = _FixedCSC(gr, gc, (4 * self.num_forces, self.nz))
        self._h_u = np.zeros(4 * self.num_forces)
        self._mu = None
        self._fz = None

        self.solver = piqp.SparseSolver()
        _apply_settings(self.solver, settings, settings.sparse_kkt_solver)
        self._ready = False

    def solve(
        self,
        ad: np.ndarray,
        bd: np.ndarray,
        x0: np.ndarray,
        ref: np.ndarray,
        legs: np.ndarray,
        mu: np.ndarray,
        fz_lo: float,
        fz_hi: float,
    ):
        """Solve one problem.

        Args:
            ad: (13, 13). bd: (13, 12). x0: (13,). ref: (H, 13).
            legs: leg of each stance force, step-major. Shape (C,). mu: Shape (C,).
        Returns:
            (x, status); the first ``3 * counts[0]`` entries of x are the step-0 forces.
        """
        h = len(self.counts)
        keep = self.keep
        vals = self._a_vals
        e = self._n_eye
        vals[e : e + self._n_ad] = np.tile(-ad[self._ad_r, self._ad_c], h - 1)
        vals[e + self._n_ad :] = -bd[keep].reshape(keep.size, 4, 3)[:, legs, :].transpose(1, 0, 2).ravel()
        a = self._a.set(vals)
        self._b[0] = ad[keep] @ x0
        self._b[1:] = ad[keep, GRAVITY] * x0[GRAVITY]
        self._c[self._x_idx] = -(ref[:, keep] * self._w_x).ravel()

        upd = {}
        if self._mu is None or not np.array_equal(mu, self._mu):
            upd["G"] = self._g.set(_friction_entries(mu, self.force_var)[2])
            self._mu = mu.copy()
        if self._fz != (fz_lo, fz_hi):
            lo = np.full(self.nz, -_INF)
            hi = np.full(self.nz, _INF)
            lo[self.force_var + 2] = fz_lo
            hi[self.force_var + 2] = fz_hi
            upd["x_l"], upd["x_u"] = lo, hi
            self._fz = (fz_lo, fz_hi)
        b = self._b.reshape(-1)
        if not self._ready:
            self.solver.setup(
                P=self.p, c=self._c, A=a, b=b, G=upd["G"], h_u=self._h_u, x_l=upd["x_l"], x_u=upd["x_u"]
            )
            self._ready = True
        else:
            self.solver.update(c=self._c, A=a, b=b, **upd)
        status = self.solver.solve()
        return self.solver.result.x, status


class SlotCache:
    """Per-process LRU cache of PIQP solvers, keyed by form and problem shape."""

    def __init__(self, max_slots: int = 256):
        self.max_slots = max_slots
        self._slots: collections.OrderedDict = collections.OrderedDict()

    def get(self, key, factory):
        slot = self._slots.get(key)
        if slot is None:
            slot = factory()
            self._slots[key] = slot
            if len(self._slots) > self.max_slots:
                self._slots.popitem(last=False)
        else:
            self._slots.move_to_end(key)
        return slot

    def clear(self) -> None:
        self._slots.clear()

    def __len__(self) -> int:
        return len(self._slots)


SLOTS = SlotCache()
"""The process-wide solver cache used by :func:`kresl_warp.mpc.stance_forces`."""


def get_slot(form: str, sched: Schedule, weights: np.ndarray, alpha: float, settings: PIQPSettings):
    """The cached solver for this form and problem shape (created on first use)."""
    if form == "dense":
        key = ("dense", sched.num_forces, settings)
        return SLOTS.get(key, lambda: DenseSlot(sched.num_forces, settings))
    if form == "sparse":
        counts = tuple(int(x) for x in sched.counts)
        key = ("sparse", counts, tuple(float(w) for w in weights), float(alpha), settings)
        return SLOTS.get(key, lambda: SparseSlot(counts, np.asarray(weights, float), alpha, settings))
    raise ValueError(f"unknown QP form {form!r}; choose 'dense' or 'sparse'")
