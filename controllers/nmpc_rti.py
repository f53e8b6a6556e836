"""The NMPC's fast path: real-time iteration (RTI) with the structure-exploiting QP solver hpipm.

Each control step takes one Gauss-Newton SQP step on the multiple-shooting problem of
:mod:`controllers.nmpc_model`, linearized at the previous solution shifted by one step. The cost
is quadratic in the states and inputs, so the Gauss-Newton Hessian is the exact, constant
Hessian; only the dynamics' Jacobians change. Everything (the RK4 model's Jacobians mapped over
the stages, the QP assembly, hpipm, the KKT residual check) is ONE CasADi function built once,
so a step costs one call with the 12 measured states and the 4 reference numbers as the only
numpy conversions (measured on the letters path: about 1.5-2 ms per step without a compiler,
against about 5 ms when the same pieces are called separately from Python).

Why hpipm: it solves the QP's banded KKT system by a Riccati recursion, linear in N. Its casadi
interface (3.8.2) needs: the variables stage-wise (x0, u0, x1, u1, ..., xN), the constraint rows
stage-wise (the gap x_{k+1} = A x_k + B u_k + b, then the stage's own constraints), ``nu`` with
N+1 entries, and ``inf`` about 1e4 (it turns the states' infinite bounds into real ones and
stalls on 1e8). Its interface returns no statistics when called inside a function, so success
is judged by the KKT residuals of the returned primal-dual point instead, which is what
matters anyway.

Warm start: the previous primal-dual solution shifted by one stage is the linearization point
and the QP's initial guess. The interface hands hpipm only the primal part (``warm_start=1``,
about 3 interior-point iterations per step); the shifted multipliers are passed but not used
by it (``warm_start=2`` then starts from zero multipliers: measured 4x slower, with failures).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
import time
from pathlib import Path

import casadi as ca
import numpy as np

from controllers.nmpc_model import Weights, reference_selector, stage_cost_diagonal, tilt_rows
from controllers.nmpc_solution import Plan, SolveResult
from quadsim import state as S

# hpipm settings chosen by measurement on the letters path: "speed" mode with the primal warm
# start takes about 3 interior-point iterations per step; its default 15-iteration cap failed
# once in 225 steps without warm start, so leave room.
HPIPM_OPTIONS = {"mode": "speed", "warm_start": 1, "iter_max": 50}
HPIPM_INF = 1e4
# KKT residual limits for accepting the QP's answer (cost gradients are O(10)).
STATIONARITY_TOL = 1e-3
FEASIBILITY_TOL = 1e-6


def cache_dir() -> Path:
    """Where compiled model code is kept: $QUADSIM_CACHE or ~/.cache/quadsim."""
    return Path(os.environ.get("QUADSIM_CACHE", Path.home() / ".cache" / "quadsim"))


def compiled(fn: ca.Function, *, flags: tuple[str, ...] = ("-O2",)) -> tuple[ca.Function, float]:
    """``fn`` compiled to a shared library with gcc, cached by the hash of its C code.

    Returns:
        The loaded function and the seconds spent compiling (0 when it came from the cache).
    """
    gen = ca.CodeGenerator(fn.name(), {"with_header": False})
    gen.add(fn)
    code = gen.dump()
    key = hashlib.sha256((code + " ".join(flags) + ca.__version__).encode()).hexdigest()[:16]
    library = cache_dir() / "nmpc" / f"{fn.name()}_{key}.so"
    seconds = 0.0
    if not library.is_file():
        library.parent.mkdir(parents=True, exist_ok=True)
        start = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            source = Path(tmp) / f"{fn.name()}.c"
            source.write_text(code)
            partial = Path(tmp) / library.name
            try:
                subprocess.run(["gcc", *flags, "-shared", "-fPIC", "-o", str(partial), str(source)],
                               check=True, capture_output=True, text=True)
            except (OSError, subprocess.CalledProcessError) as exc:
                detail = getattr(exc, "stderr", "") or str(exc)
                raise RuntimeError(f"compiling the NMPC model failed (is gcc installed?): {detail}") from exc
            os.replace(partial, library)  # atomic: a concurrent process never loads half a file
        seconds = time.perf_counter() - start
    return ca.external(fn.name(), str(library)), seconds


class RtiSolver:
    """Real-time-iteration NMPC solver (see the module docstring).

    Args:
        model: the prediction model F(x, u) -> x_next over one step (CasADi SX function).
        u_trim: trim thrusts u_s (4,).
        u_min, u_max: rotor thrust bounds (4,).
        horizon: N, steps in the horizon.
        weights: the cost weights.
        tilt_limit: soft limit on |alpha|, |beta| [rad], or None for none.
        sqp_iterations: SQP iterations per control step (1 is the real-time iteration; more
            converge towards the NLP's solution, for comparisons).
        step_tol: SQP iterations stop early once the step's infinity norm is below this.
        compile_model: compile the linearization with gcc (cached; see :func:`compiled`).
    """

    name = "rti-hpipm"

    def __init__(
        self,
        model: ca.Function,
        u_trim: np.ndarray,
        u_min: np.ndarray,
        u_max: np.ndarray,
        *,
        horizon: int,
        weights: Weights,
        tilt_limit: float | None = None,
        sqp_iterations: int = 1,
        step_tol: float = 1e-6,
        compile_model: bool = False,
    ) -> None:
        if sqp_iterations < 1:
            raise ValueError(f"sqp_iterations must be >= 1, got {sqp_iterations}")
        start = time.perf_counter()
        self.horizon, self.sqp_iterations, self.step_tol = horizon, sqp_iterations, step_tol
        self.u_trim = np.asarray(u_trim, dtype=float)
        self.soft_tilt = tilt_limit is not None
        self.nv = S.NU + (1 if self.soft_tilt else 0)  # stage inputs: thrusts (+ tilt slack)
        self.ns = S.NX + self.nv
        self.nw = horizon * self.ns + S.NX
        self.compile_s = 0.0
        jacobians = self._jacobian_function(model, compile_model)
        self._layout()
        self._step = self._build(jacobians, weights, tilt_limit, np.asarray(u_min), np.asarray(u_max))
        self._shift = self._build_shift()
        self.build_s = time.perf_counter() - start - self.compile_s
        self.reset()

    # -- indices of the stage-wise layout -------------------------------------------------
    def _x_index(self, k: int) -> np.ndarray:
        return k * self.ns + np.arange(S.NX)

    def _v_index(self, k: int) -> np.ndarray:
        return k * self.ns + S.NX + np.arange(self.nv)

    def _layout(self) -> None:
        """Row blocks of the constraints: per stage k the gap (12), then tilt rows (4, k >= 1)."""
        n = self.horizon
        self.ng = [0] + [4 if self.soft_tilt else 0] * (n - 1) + [0]
        rows, gap_rows, tilt_rows_ = 0, [], []
        for k in range(n):
            gap_rows.append(rows + np.arange(S.NX))
            rows += S.NX
            tilt_rows_.append(rows + np.arange(self.ng[k]))
            rows += self.ng[k]
        self.na, self.gap_rows, self.tilt_rows = rows, gap_rows, tilt_rows_

    # -- the one function per step ---------------------------------------------------------
    def _jacobian_function(self, model: ca.Function, compile_model: bool) -> ca.Function:
        x, u = ca.SX.sym("x", S.NX), ca.SX.sym("u", S.NU)
        x_next = model(x, u)
        # cse: the RK4 stages share many subexpressions with their derivatives (~15 % fewer ops).
        jac = ca.Function("nmpc_jacobians", [x, u],
                          [x_next, ca.jacobian(x_next, x), ca.jacobian(x_next, u)], {"cse": True})
        if compile_model:
            jac, self.compile_s = compiled(jac)
        return jac.map(self.horizon)

    def _build(self, jacobians: ca.Function, weights: Weights, tilt_limit: float | None,
               u_min: np.ndarray, u_max: np.ndarray) -> ca.Function:
        n, nx, nu, nv, ns, nw = self.horizon, S.NX, S.NU, self.nv, self.ns, self.nw
        q, r = stage_cost_diagonal(weights)

        # Constant Hessian diag(2 w) and gradient -2 w * w_ref(ref), w_ref linear in ref.
        hess = np.zeros(nw)
        ref_map = np.zeros((nw, 4))
        ref_const = np.zeros(nw)
        selector = reference_selector()
        for k in range(n + 1):
            if k > 0:
                hess[self._x_index(k)] = q
                ref_map[self._x_index(k)] = selector
            if k < n:
                hess[self._v_index(k)[:nu]] = r
                ref_const[self._v_index(k)[:nu]] = self.u_trim
                if self.soft_tilt:
                    hess[self._v_index(k)[nu]] = weights.tilt_slack
        h = ca.DM(ca.Sparsity.diag(nw), 2 * hess)

        # Variable bounds: x0 fixed to the measurement (set per call), thrusts, slack >= 0.
        lbw, ubw = np.full(nw, -np.inf), np.full(nw, np.inf)
        for k in range(n):
            lbw[self._v_index(k)[:nu]], ubw[self._v_index(k)[:nu]] = u_min, u_max
            if self.soft_tilt:
                lbw[self._v_index(k)[nu]] = 0.0

        # The -I of x_{k+1} in each gap row block, and the constant tilt rows [C 0 -1].
        minus_eye = np.zeros((self.na, nw))
        for k in range(n):
            minus_eye[self.gap_rows[k], self._x_index(k + 1)] = -1.0
        tilt_block = np.hstack([tilt_rows(), np.zeros((4, nu)), -np.ones((4, 1))])

        w_guess = ca.MX.sym("w", nw)
        lam_a0, lam_x0 = ca.MX.sym("lam_a", self.na), ca.MX.sym("lam_x", nw)
        x_meas, ref = ca.MX.sym("x0", nx), ca.MX.sym("ref", 4)

        w_lin = ca.vertcat(x_meas, w_guess[nx:])  # linearize stage 0 at the measured state
        stages = ca.reshape(w_lin[: n * ns], ns, n)
        x_next, a, b = jacobians(stages[:nx, :], stages[nx:nx + nu, :])
        blocks = []
        for k in range(n):
            gap = ca.horzcat(a[:, k * nx:(k + 1) * nx], b[:, k * nu:(k + 1) * nu], ca.MX(nx, nv - nu))
            blocks.append(ca.vertcat(gap, ca.DM(tilt_block)) if self.ng[k] else gap)
        stage_jac = ca.diagcat(*blocks)
        jac = ca.horzcat(stage_jac, ca.MX(self.na, nx)) + ca.sparsify(ca.DM(minus_eye))

        # Linearized gaps: x_{k+1} - A x_k - B u_k = F(xbar, ubar) - A xbar - B ubar.
        gap_rows = np.concatenate(self.gap_rows)
        offset = ca.mtimes(stage_jac, w_lin[: n * ns])[gap_rows.tolist()] - ca.vec(x_next)
        lba = ca.MX(ca.DM(np.full(self.na, -np.inf)))
        uba = ca.MX(ca.DM(np.full(self.na, tilt_limit if self.soft_tilt else np.inf)))
        lba[gap_rows.tolist()] = offset
        uba[gap_rows.tolist()] = offset

        g = ca.mtimes(ca.DM(-2 * hess[:, None] * ref_map), ref) + ca.DM(-2 * hess * ref_const)
        lbx = ca.vertcat(x_meas, ca.DM(lbw[nx:]))
        ubx = ca.vertcat(x_meas, ca.DM(ubw[nx:]))

        qp = ca.conic("nmpc_qp", "hpipm", {"h": h.sparsity(), "a": jac.sparsity()}, {
            "N": n, "nx": [nx] * (n + 1), "nu": [nv] * n + [0], "ng": self.ng,
            "inf": HPIPM_INF, "error_on_fail": False, "hpipm": HPIPM_OPTIONS,
        })
        sol = qp(h=h, g=g, a=jac, lba=lba, uba=uba, lbx=lbx, ubx=ubx,
                 x0=w_lin, lam_a0=lam_a0, lam_x0=lam_x0)
        w, lam_a, lam_x = sol["x"], sol["lam_a"], sol["lam_x"]

        jw = ca.mtimes(jac, w)
        residuals = ca.vertcat(
            ca.norm_inf(ca.mtimes(h, w) + g + ca.mtimes(jac.T, lam_a) + lam_x),
            ca.norm_inf(ca.fmax(lba - jw, 0) + ca.fmax(jw - uba, 0)),
            ca.norm_inf(ca.fmax(lbx - w, 0) + ca.fmax(w - ubx, 0)),
            ca.norm_inf(w - w_lin),
        )
        plan = ca.reshape(w[: n * ns], ns, n)
        states = ca.horzcat(plan[:nx, :], w[n * ns:])
        return ca.Function(
            "nmpc_rti", [w_guess, lam_a0, lam_x0, x_meas, ref],
            [w, lam_a, lam_x, states, plan[nx:nx + nu, :], residuals],
            ["w", "lam_a", "lam_x", "x0", "ref"], ["w_opt", "lam_a_opt", "lam_x_opt", "X", "U", "res"],
        )

    def _build_shift(self) -> ca.Function:
        """Primal and dual warm start one step later: stage k takes stage k+1's values."""
        n = self.horizon
        w_index = np.concatenate(
            [np.concatenate([self._x_index(min(k + 1, n)), self._v_index(min(k + 1, n - 1))]) for k in range(n)]
            + [self._x_index(n)]
        )
        a_index = np.concatenate([
            np.concatenate([self.gap_rows[min(k + 1, n - 1)],
                            self.tilt_rows[min(k + 1, n - 1)] if self.ng[k] else np.array([], int)])
            for k in range(n)
        ])
        w, lam_a, lam_x = ca.MX.sym("w", self.nw), ca.MX.sym("lam_a", self.na), ca.MX.sym("lam_x", self.nw)
        return ca.Function("nmpc_shift", [w, lam_a, lam_x],
                           [w[w_index.tolist()], lam_a[a_index.astype(int).tolist()], lam_x[w_index.tolist()]])

    # -- per step ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the warm start; the next solve starts from hover at the measured state."""
        self._w: ca.DM | None = None
        self._lam_a = ca.DM.zeros(self.na)
        self._lam_x = ca.DM.zeros(self.nw)

    def _hover_guess(self, x: np.ndarray) -> ca.DM:
        w = np.zeros(self.nw)
        for k in range(self.horizon + 1):
            w[self._x_index(k)] = x
            if k < self.horizon:
                w[self._v_index(k)[: S.NU]] = self.u_trim
        return ca.DM(w)

    def solve(self, x: np.ndarray, ref: np.ndarray) -> SolveResult:
        """One control step from measured state x (12,) towards ref (x, y, z, yaw)."""
        if self._w is None:
            w, lam_a, lam_x = self._hover_guess(x), self._lam_a, self._lam_x
        else:
            w, lam_a, lam_x = self._shift(self._w, self._lam_a, self._lam_x)
        # Until a solve succeeds the warm start is this shifted guess, so that a failure
        # followed by a success still starts from the plan shifted the right number of steps.
        self._w, self._lam_a, self._lam_x = w, lam_a, lam_x
        x, ref = np.asarray(x, dtype=float), np.asarray(ref, dtype=float)
        status, done = "solved", 0
        for done in range(1, self.sqp_iterations + 1):
            out = self._step(w, lam_a, lam_x, x, ref)
            res = np.asarray(out[5]).ravel()
            if not np.all(np.isfinite(res)):
                status = "qp failed: non-finite solution"
            elif res[0] > STATIONARITY_TOL or max(res[1], res[2]) > FEASIBILITY_TOL:
                status = f"qp failed: KKT residuals stationarity {res[0]:.1e}, feasibility {max(res[1:3]):.1e}"
            if status != "solved":
                return SolveResult(None, status, done)
            w, lam_a, lam_x = out[0], out[1], out[2]
            if res[3] < self.step_tol:
                break
        self._w, self._lam_a, self._lam_x = w, lam_a, lam_x
        return SolveResult(Plan(x=np.asarray(out[3]).T, u=np.asarray(out[4]).T), status, done)

