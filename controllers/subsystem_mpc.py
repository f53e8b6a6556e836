"""Linear MPC of one single-input subsystem of the course (x, y, z or yaw).

:class:`SubsystemMPC` solves, every step, the condensed QP

    min_dU  sum_{k<N} dx_k' Q dx_k + dU_k' R dU_k + dx_N' P dx_N
    s.t.    dx_{k+1} = A dx_k + B dU_k,   dx_0 = x - x_s,
            x_min <= x_s + dx_k <= x_max   (k = 1..N),   u_min <= u_s + dU_k <= u_max,
            dx_N in lambda * X_f

in deviations from a steady-state target (x_s, u_s): min u_s^2 subject to x_s = A x_s + B (u_s + d),
C x_s = r. Regulation is the special case r = 0, d = 0. P is the DARE solution (so the finite
horizon reproduces the infinite-horizon LQR cost wherever no constraint binds) and X_f is the
maximal positively invariant set of the LQR closed loop under the constraints.

Terminal set in tracking: the report dropped it. Here it is kept, shifted to the target and
scaled by the largest lambda in (0, 1] for which lambda times the original constraint set fits
inside the constraints seen from the target. A scaled invariant set of a linear system stays
invariant, so the recursive-feasibility guarantee survives tracking; for the course's
subsystems the constrained components of every target are zero (lambda = 1, the set is just
shifted) unless a disturbance estimate moves u_s (offset-free z: lambda < 1), and lambda <= 0
means the target itself violates a bound: the reference cannot be held (reported, never flown
silently). With N = 40 the set never binds on the letters path (the flown track is the same
without it, ``MPCSettings(terminal_set=False)``); it does bind, and refuse, for steps beyond
~11 m from rest, which no 8 s horizon can settle under the tilt bound.

The QP is built once (dense, proxsuite) in the LQR-prestabilized input dU_k = -K dx_k + c_k, in
which its Hessian is a multiple of the identity and its linear term zero (see
``SubsystemMPC._condense``): per step only the bound vectors change, and each solve is
warm-started from the previous one (skipped when c = 0 is feasible, which is then optimal). A
failed solve falls back to the rest of the previous plan (feasible for the model by
construction) for a few steps, then to the saturated LQR law, and says so in the step's
diagnostics.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.linalg
import scipy.optimize
from proxsuite import proxqp

from controllers.invariant_set import Polytope, maximal_invariant_set
from quadsim.quad import Subsystem

# The course's bounds on the subsystem inputs v (deviation from trim, course units) and on the
# tilt angles, which keep the quad where the hover linearization holds.
COURSE_INPUT_LIMITS = {"x": (-0.3, 0.3), "y": (-0.3, 0.3), "z": (-0.2, 0.3), "yaw": (-0.2, 0.2)}
COURSE_STATE_LIMITS = {"alpha": 0.035, "beta": 0.035}  # |angle| [rad]

# Constraint rows whose bounds are this large count as absent.
_INF = 1e20
_SOLVED = proxqp.QPSolverOutput.PROXQP_SOLVED
_DUALITY_GAP_TOL = 1e-6  # [cost units], see SubsystemMPC._build_qp


@dataclasses.dataclass(frozen=True)
class MPCSettings:
    """Tuning of a subsystem MPC; the defaults are the report's.

    Attributes:
        horizon: N, prediction steps (N * Ts seconds of look-ahead).
        q: state weight Q, a scalar (Q = q I) or an (n, n) positive semidefinite matrix.
        r: input weight R > 0.
        terminal_set: constrain x_N to the (shifted, scaled) maximal invariant set; False keeps
            the terminal cost only.
        eps_abs: QP tolerance; constraints hold to about this (course units).
        max_iter: QP (outer) iteration limit; beyond it the step falls back.
        fallback_plan_steps: consecutive failed steps flown on the rest of the last good plan
            before the saturated LQR takes over. The plan is open loop: on a plant that differs
            from the model (a payload) replaying it for the whole horizon (8 s) drifts far; the
            LQR feeds back the measured state.
    """

    horizon: int = 40
    q: float | np.ndarray = 10.0
    r: float = 100.0
    terminal_set: bool = True
    eps_abs: float = 1e-8
    max_iter: int = 60
    fallback_plan_steps: int = 5

    def __post_init__(self) -> None:
        if self.fallback_plan_steps < 0:
            raise ValueError(f"fallback_plan_steps must be >= 0, got {self.fallback_plan_steps}")
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) or self.horizon < 1:
            raise ValueError(f"horizon N must be an integer >= 1, got {self.horizon!r}")
        if not (np.isfinite(self.r) and self.r > 0):
            raise ValueError(f"input weight R must be > 0, got {self.r}")
        if not (self.eps_abs > 0 and self.max_iter >= 1):
            raise ValueError("eps_abs must be > 0 and max_iter >= 1")

    def q_matrix(self, n: int) -> np.ndarray:
        """Q as an (n, n) matrix; raises ValueError unless symmetric positive semidefinite."""
        q = np.asarray(self.q, dtype=float)
        q = q * np.eye(n) if q.ndim == 0 else q
        if q.shape != (n, n) or not np.all(np.isfinite(q)):
            raise ValueError(f"Q must be a scalar or a finite ({n}, {n}) matrix, got shape {q.shape}")
        if not np.allclose(q, q.T) or np.linalg.eigvalsh(q).min() < -1e-10:
            raise ValueError("Q must be symmetric positive semidefinite (e.g. q = 10 for Q = 10 I)")
        return q


@dataclasses.dataclass(frozen=True)
class Limits:
    """Bounds of a subsystem (use +-inf for none).

    Attributes:
        u_min, u_max: input bounds (deviation from trim, course units).
        x_min, x_max: (n,) state bounds in the subsystem's state order.
    """

    u_min: float
    u_max: float
    x_min: tuple[float, ...]
    x_max: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.x_min) != len(self.x_max):
            raise ValueError("x_min and x_max must have the same length")
        lo = np.array([self.u_min, *self.x_min], dtype=float)
        hi = np.array([self.u_max, *self.x_max], dtype=float)
        if np.any(np.isnan(lo) | np.isnan(hi)) or np.any(lo > hi):
            raise ValueError(f"bounds must satisfy lower <= upper, got lower {lo.tolist()} upper {hi.tolist()}")
        if np.any(lo >= 0) or np.any(hi <= 0):
            raise ValueError(
                "the trim point (zero deviation) must lie strictly inside every bound, got "
                f"lower {lo.tolist()} upper {hi.tolist()}"
            )


def course_limits(sub: Subsystem) -> Limits:
    """The course's bounds for subsystem ``sub`` (input box, |tilt| <= 0.035 rad)."""
    bound = [COURSE_STATE_LIMITS.get(name, np.inf) for name in sub.state_names]
    u_min, u_max = COURSE_INPUT_LIMITS[sub.name]
    return Limits(u_min, u_max, tuple(-b for b in bound), tuple(bound))


@dataclasses.dataclass
class Solution:
    """One subsystem step.

    Attributes:
        u: input to apply (deviation from trim).
        status: ``"solved"`` or why a fallback was used.
        iterations: QP iterations.
        x_pred: (N+1, n) predicted sub-state, absolute.
        u_pred: (N,) planned inputs, absolute.
        fallback: True when ``u`` did not come from a successful solve.
        target: steady state (x_s (n,), u_s) that was tracked.
    """

    u: float
    status: str
    iterations: int
    x_pred: np.ndarray
    u_pred: np.ndarray
    fallback: bool
    target: tuple[np.ndarray, float]


class SubsystemMPC:
    """MPC of one discrete single-input subsystem x+ = A x + B (u + d), output C x.

    Args:
        sub: a discretized subsystem (``Quad.decompose(ts)``).
        limits: its bounds (default: the course's).
        settings: horizon and weights.

    Raises:
        ValueError: for meaningless settings (see :class:`MPCSettings`, :class:`Limits`) or a
            subsystem that is not discretized.
    """

    def __init__(self, sub: Subsystem, *, limits: Limits | None = None, settings: MPCSettings = MPCSettings()):
        if sub.Ad is None or sub.Bd is None:
            raise ValueError(f"subsystem {sub.name} is not discretized; use Quad.decompose(ts)")
        self.sub, self.settings = sub, settings
        self.limits = limits if limits is not None else course_limits(sub)
        n, N = sub.nx, settings.horizon
        if len(self.limits.x_min) != n:
            raise ValueError(f"subsystem {sub.name} has {n} states but its limits have {len(self.limits.x_min)}")
        self.A, self.B, self.C = sub.Ad, sub.Bd, sub.C
        self.Q, self.R = settings.q_matrix(n), float(settings.r)
        try:
            self.P = scipy.linalg.solve_discrete_are(self.A, self.B, self.Q, np.array([[self.R]]))
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ValueError(f"subsystem {sub.name}: no LQR solution for this Q ({exc}); weight every mode") from exc
        self.K = np.linalg.solve(self.R + self.B.T @ self.P @ self.B, self.B.T @ self.P @ self.A)  # (1, n)
        radius = np.abs(np.linalg.eigvals(self.A - self.B @ self.K)).max()
        if radius >= 1.0 - 1e-9:
            raise ValueError(
                f"subsystem {sub.name}: the LQR closed loop is not stable (spectral radius {radius:.6g}): Q "
                "leaves a marginal mode unweighted; weight every state, e.g. q = 10 for Q = 10 I"
            )
        self._x_lo, self._x_hi = np.array(self.limits.x_min, float), np.array(self.limits.x_max, float)
        self.terminal = self._terminal_set() if settings.terminal_set else None
        self._steady_state_map()
        self._condense(n, N)
        self._key: tuple[float, float] | None = None  # the (r, d) whose target bounds are cached
        self.reset()

    # ---- construction -------------------------------------------------------------------------

    def _admissible_set(self) -> Polytope:
        """State and input (through u = -K x) constraints of the LQR closed loop, in x."""
        eye = np.eye(self.sub.nx)
        rows = [(eye[i], self._x_hi[i]) for i in range(self.sub.nx) if np.isfinite(self._x_hi[i])]
        rows += [(-eye[i], -self._x_lo[i]) for i in range(self.sub.nx) if np.isfinite(self._x_lo[i])]
        if np.isfinite(self.limits.u_max):
            rows.append((-self.K[0], self.limits.u_max))
        if np.isfinite(self.limits.u_min):
            rows.append((self.K[0], -self.limits.u_min))
        if not rows:
            return Polytope(np.zeros((0, self.sub.nx)), np.zeros(0))
        return Polytope(np.array([r for r, _ in rows]), np.array([b for _, b in rows]))

    def _terminal_set(self) -> Polytope:
        a_cl = self.A - self.B @ self.K
        return maximal_invariant_set(a_cl, self._admissible_set())

    def _steady_state_map(self) -> None:
        """(x_s, u_s) = s_r r + s_d d from the KKT system of min u_s^2 s.t. the steady-state equations."""
        n = self.sub.nx
        m = np.block([[self.A - np.eye(n), self.B], [self.C, np.zeros((1, 1))]])  # rows: dynamics, output
        w = np.zeros((n + 1, n + 1))
        w[n, n] = 1.0
        kkt = np.block([[w, m.T], [m, np.zeros_like(m)]])
        if abs(np.linalg.det(kkt)) < 1e-12:
            raise ValueError(f"subsystem {self.sub.name}: no unique steady state tracks its output")
        z = np.linalg.inv(kkt)[: n + 1, n + 1:]  # maps the right-hand side (-B d, r) to (x_s, u_s)
        self._s_r = z[:, n]
        self._s_d = -z[:, :n] @ self.B[:, 0]

    def _target_z(self, r: float, d: float) -> np.ndarray:
        """z = (x_s (n), u_s) for output r and disturbance d."""
        return self._s_r * r + self._s_d * d

    def _condense(self, n: int, N: int) -> None:
        """Prediction over k = 0..N with the input pre-stabilized by the LQR gain.

        With dU_k = -K dx_k + c_k and P the DARE solution, the cost telescopes to
        dx0' P dx0 + sum_k c_k' (R + B'PB) c_k: the Hessian is a multiple of the identity (the
        plain condensed Hessian of the x subsystem has condition number ~7e5, which makes the
        QP solver crawl) and the linear term is zero. Only the constraint bounds depend on x.
        """
        a_cl = self.A - self.B @ self.K
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(a_cl @ powers[-1])
        phi = np.vstack(powers)  # dx = phi dx0 + gamma c, rows k = 0..N
        gamma = np.zeros(((N + 1) * n, N))
        for k in range(1, N + 1):
            for j in range(k):
                gamma[k * n:(k + 1) * n, j] = (powers[k - 1 - j] @ self.B)[:, 0]
        input_g = np.eye(N) - np.kron(np.eye(N), self.K) @ gamma[: N * n]  # dU = input_g c + input_d dx0
        input_d = -np.kron(np.eye(N), self.K) @ phi[: N * n]
        self._pred_map = np.hstack([phi, gamma])  # dx = pred_map (dx0, c)
        self._input_map = np.hstack([input_d, input_g])  # dU = input_map (dx0, c)
        self._zero_c = np.zeros(N)
        self._H = (self.R + float((self.B.T @ self.P @ self.B)[0, 0])) * np.eye(N)
        # Constraint rows lo <= G c + D dx0 <= hi: inputs k < N, bounded states k = 1..N (k < N
        # with a terminal set, which lies inside them), terminal set.
        lim = self.limits
        self._input_rows = np.isfinite(lim.u_min) or np.isfinite(lim.u_max)
        bounded = [i for i in range(n) if np.isfinite(self._x_lo[i]) or np.isfinite(self._x_hi[i])]
        last = N - 1 if self.terminal is not None else N
        rows = [k * n + i for k in range(1, last + 1) for i in bounded]
        self._state_rows = np.array(bounded * last, dtype=int)
        g_rows, d_rows = [gamma[rows]], [phi[rows]]
        if self._input_rows:
            g_rows.insert(0, input_g)
            d_rows.insert(0, input_d)
        if self.terminal is not None:
            g_rows.append(self.terminal.H @ gamma[N * n:])
            d_rows.append(self.terminal.H @ phi[N * n:])
        G, D = np.vstack(g_rows), np.vstack(d_rows)
        # Unit-norm rows: the course's bounds span 0.035 rad to metres.
        norms = np.linalg.norm(G, axis=1)
        self._row_weight = 1.0 / np.where(norms > 1e-12, norms, 1.0)
        self._G, self._D = G * self._row_weight[:, None], D * self._row_weight[:, None]
        self._precompute_bounds(n, N, bounded, last)

    def _precompute_bounds(self, n: int, N: int, bounded: list[int], last: int) -> None:
        """Row bounds as affine functions of the target z = (x_s, u_s), so a step costs two products."""
        lim, w = self.limits, self._row_weight
        shift = [np.zeros((len(bounded) * last, n + 1))]
        shift[0][np.arange(len(bounded) * last), self._state_rows] = 1.0
        lo, hi = [self._x_lo[self._state_rows]], [self._x_hi[self._state_rows]]
        if self._input_rows:
            shift.insert(0, np.eye(1, n + 1, n).repeat(N, axis=0))
            lo.insert(0, np.full(N, lim.u_min))
            hi.insert(0, np.full(N, lim.u_max))
        n_terminal = len(self.terminal.h) if self.terminal is not None else 0
        shift.append(np.zeros((n_terminal, n + 1)))
        lo.append(np.full(n_terminal, -np.inf))
        hi.append(np.zeros(n_terminal))
        self._row_shift = np.vstack(shift) * w[:, None]
        self._lo_fixed = np.clip(np.concatenate(lo) * w, -_INF, _INF)
        self._hi_fixed = np.clip(np.concatenate(hi) * w, -_INF, _INF)
        self._hi_terminal = np.zeros_like(self._hi_fixed)
        if n_terminal:
            self._hi_terminal[-n_terminal:] = self.terminal.h * w[-n_terminal:]
        # target_scale: each finite bound b of (x, u) allows lambda <= 1 - shift / b.
        bounds = np.array([*self._x_lo, *self._x_hi, lim.u_min, lim.u_max])
        index = np.array([*range(n), *range(n), n, n])
        finite = np.isfinite(bounds)
        self._bound_index, self._inv_bound = index[finite], 1.0 / bounds[finite]

    def _build_qp(self) -> proxqp.dense.QP:
        N, m = self.settings.horizon, self._G.shape[0]
        qp = proxqp.dense.QP(N, 0, m, False)
        # proxsuite 0.8: the warm-start mode must be chosen before init(), and update() is only
        # safe after a first solve().
        qp.settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        qp.settings.eps_abs, qp.settings.eps_rel = self.settings.eps_abs, 0.0
        qp.settings.max_iter = self.settings.max_iter
        # Only g = 0 and the bounds change between solves, so the previous (c, y) still has zero
        # primal and dual residuals while stale multipliers break complementarity: without the
        # duality-gap test proxsuite stops after 0 iterations on the outdated plan. The gap is in
        # cost units (x'Px ~ 1..100 here); 1e-6 is as tight as degenerate plans (many bounds
        # active at once) reach, 1e-8 made such feasible QPs run out of iterations.
        qp.settings.check_duality_gap = True
        qp.settings.eps_duality_gap_abs, qp.settings.eps_duality_gap_rel = _DUALITY_GAP_TOL, 0.0
        # proxsuite proves infeasibility slowly (0.2-5 s on the x subsystem): few inner
        # iterations per outer one bound a failing solve to 20-60 ms, while the hardest feasible
        # problems met (a 11 m step from rest) still solve in ~50 iterations.
        qp.settings.max_iter_in = 10
        # Its default infeasibility certificate (1e-4) also fires on feasible but nearly
        # degenerate QPs (starts on the edge of the feasible set); a real infeasibility then
        # ends at max_iter instead, bounded as above.
        qp.settings.eps_primal_inf = 1e-9
        _, _, lo, hi = self._target_bounds(0.0, 0.0)
        if m:
            qp.init(self._H, np.zeros(N), None, None, self._G, lo, hi)
        else:
            qp.init(self._H, np.zeros(N), None, None, None, None, None)
        qp.solve()
        return qp

    # ---- per step -----------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the previous plan (the fallback) and the QP's warm start.

        The QP is set up again (~0.3 ms; the condensed matrices are kept), so a reset controller
        flies like a new one: a sweep reuses one controller for many flights, and a warm start
        from the last flight's final solve changed the next flight's plans by ~1e-8.
        """
        self._plan: np.ndarray | None = None  # absolute inputs still ahead in the last good plan
        self._failures = 0  # consecutive steps without a solution
        self._qp = self._build_qp()

    def target(self, r: float = 0.0, d: float = 0.0) -> tuple[np.ndarray, float]:
        """Steady state (x_s (n,), u_s) holding output r under input disturbance d."""
        z = self._target_z(r, d)
        return z[:-1], float(z[-1])

    def target_scale(self, r: float = 0.0, d: float = 0.0) -> float:
        """Largest lambda <= 1 with lambda * (constraint set) inside the constraints around the target.

        lambda <= 0 means the target violates (or touches) a bound.
        """
        return self._scale(self._target_z(r, d))

    def _scale(self, z: np.ndarray) -> float:
        return float(min(1.0, (1.0 - z[self._bound_index] * self._inv_bound).min(initial=1.0)))

    def _target_bounds(self, r: float, d: float) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
        """Target z = (x_s, u_s), its scale and the row bounds before the D dx0 term.

        Cached: on the course's references the target changes at a few waypoints only.
        """
        if (r, d) != self._key:
            z = self._target_z(r, d)
            scale = self._scale(z)
            offset = self._row_shift @ z
            lo, hi = self._lo_fixed - offset, self._hi_fixed + scale * self._hi_terminal - offset
            self._key, self._cached = (r, d), (z, scale, lo, hi)
        return self._cached

    def is_feasible(self, x: np.ndarray, r: float = 0.0, d: float = 0.0) -> bool:
        """Whether the QP from sub-state x has a feasible plan (decided by an LP, not the QP solver)."""
        z, scale, lo, hi = self._target_bounds(r, d)
        if scale <= 0:
            return False
        offset = self._D @ (np.asarray(x, float) - z[:-1])
        a_ub = np.vstack([self._G, -self._G])
        b_ub = np.concatenate([hi - offset, offset - lo])
        finite = b_ub < _INF / 2
        res = scipy.optimize.linprog(
            np.zeros(self.settings.horizon), A_ub=a_ub[finite], b_ub=b_ub[finite],
            bounds=(None, None), method="highs", options={"presolve": False},  # see invariant_set
        )
        return res.status == 0

    def solve(self, x: np.ndarray, r: float = 0.0, d: float = 0.0) -> Solution:
        """One MPC step from sub-state x (n,) towards output r under estimated disturbance d."""
        x = np.asarray(x, dtype=float)
        z, scale, lo, hi = self._target_bounds(r, d)
        xs, us = z[:-1], float(z[-1])
        if scale <= 0:
            # The last plan heads for a different target: push towards this one as hard as allowed.
            self._plan = None
            return self._fallback(x, xs, us, 0, f"infeasible target: holding it needs v = {us:.3g} "
                                  f"outside [{self.limits.u_min:g}, {self.limits.u_max:g}]")
        dx0 = x - xs
        offset = self._D @ dx0
        lo, hi = lo - offset, hi - offset
        if lo.max(initial=-np.inf) <= 0.0 <= hi.min(initial=np.inf):
            # The Hessian is a multiple of I and g = 0: when c = 0 (the LQR input) is feasible it
            # is the exact optimum, and the solver (~50 us even at 0 iterations) is not needed.
            c, iterations = self._zero_c, 0
        else:
            iterations = 0
            for _ in range(2):
                self._qp.update(l=lo, u=hi)
                self._qp.solve()
                results = self._qp.results
                iterations += int(results.info.iter)
                if results.info.status == _SOLVED:
                    break
                # Warm-started from a distant problem, proxsuite sometimes declares a feasible QP
                # infeasible, and a failed solve poisons the next warm start: retry once from a
                # fresh solver.
                self._qp = self._build_qp()
            else:
                why = f"QP {results.info.status.name.removeprefix('PROXQP_').lower()}"
                return self._fallback(x, xs, us, iterations, why)
            c = results.x
        dx0_c = np.concatenate([dx0, c])
        u_pred = us + self._input_map @ dx0_c
        x_pred = (self._pred_map @ dx0_c).reshape(-1, self.sub.nx) + xs
        self._plan, self._failures = u_pred[1:], 0
        # The input bounds hold exactly, not only to the solver tolerance.
        u0 = min(max(float(u_pred[0]), self.limits.u_min), self.limits.u_max)
        return Solution(u0, "solved", iterations, x_pred, u_pred, False, (xs, us))

    def _fallback(self, x: np.ndarray, xs: np.ndarray, us: float, iterations: int, why: str) -> Solution:
        """The rest of the last good plan for a few steps, then the saturated LQR law."""
        N = self.settings.horizon
        self._failures += 1
        planned = self._plan if self._plan is not None else np.zeros(0)
        if self._failures > self.settings.fallback_plan_steps:
            planned = np.zeros(0)
        how = "previous plan" if len(planned) else "saturated LQR"
        u_pred, x_pred = np.empty(N), np.empty((N + 1, self.sub.nx))
        x_pred[0] = x
        for k in range(N):
            u_k = planned[k] if k < len(planned) else us - float(self.K[0] @ (x_pred[k] - xs))
            u_pred[k] = min(max(u_k, self.limits.u_min), self.limits.u_max)
            x_pred[k + 1] = xs + self.A @ (x_pred[k] - xs) + self.B[:, 0] * (u_pred[k] - us)
        self._plan = planned[1:] if len(planned) else None
        return Solution(float(u_pred[0]), f"{why}; {how}", iterations, x_pred, u_pred, True, (xs, us))


def closed_loop(mpc: SubsystemMPC, x0: np.ndarray, *, r: float = 0.0, steps: int) -> tuple[np.ndarray, np.ndarray, list[Solution]]:
    """Run ``mpc`` on its own linear model (no disturbance).

    Returns:
        x (steps+1, n) states, u (steps,) inputs, and each step's :class:`Solution`.
    """
    mpc.reset()
    xs, us, sols = [np.asarray(x0, dtype=float)], [], []
    for _ in range(steps):
        sol = mpc.solve(xs[-1], r)
        sols.append(sol)
        us.append(sol.u)
        xs.append(mpc.A @ xs[-1] + mpc.B[:, 0] * sol.u)
    return np.array(xs), np.array(us), sols
