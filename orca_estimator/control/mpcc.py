"""Model predictive contouring control (MPCC) in the spirit of Liniger, Domahidi and Morari,
"Optimization-based autonomous racing of 1:43 scale RC cars" (2015): maximise progress along
the track's centre line, penalise the contouring and lag errors, keep the car inside the track
(soft, with slack) and its tyres in their linear range, within input and input-rate limits.

One sparse QP per control period, solved by OSQP and warm-started from the previous solution.
The model is the estimator's own single-track model (core/model.py: tyres, motor, friction
ellipse), stepped by Euler sub-steps and linearised along the previous solution shifted by
one step (a real-time iteration of sequential quadratic programming).

Stage k = 0..N holds the car state x = [Px, vx, Py, vy, psi, psi_dot] and the progress s
[m along the centre line]; stage k = 0..N-1 the inputs u = [D, delta, vs] (vs: the progress
speed) and the slack of the track constraint.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import time
from dataclasses import dataclass, field

import numpy as np
import osqp
from scipy import sparse

from orca_estimator.control.recovery import Recovery, RecoveryConfig
from orca_estimator.core.angles import wrap
from orca_estimator.core.model import NX, SingleTrackModel
from orca_estimator.track import Track

NS = NX + 1  # car state and progress
NI = 3  # D, delta, vs
S_IDX = NX  # the progress in a stage's state


@dataclass(frozen=True)
class MpccConfig:
    """config/mpcc.yaml (the mpc_node section, keys `mpc.<field>`). Defaults: tuned on the
    simulated ORCA car with the truth as its state (bench/closed_loop.py --controller mpc)."""

    horizon_steps: int = 30  # N
    ts_s: float = 0.02  # control period and step of the horizon [s]
    substeps: int = 1  # Euler sub-steps per step of the horizon
    q_contour: float = 200.0  # weight of the contouring error [1/m^2]
    q_lag: float = 500.0  # weight of the lag error [1/m^2]
    q_progress: float = 200.0  # reward of the progress speed [s/m]
    r_duty_rate: float = 0.05  # weight of the change of D per step
    r_steering_rate: float = 20.0  # weight of the change of delta per step [1/rad^2]
    r_progress_rate: float = 0.01  # weight of the change of vs per step [s^2/m^2]
    q_slack: float = 1e5  # quadratic weight of the track constraint's slack [1/m^2]
    l_slack: float = 5000.0  # linear weight of the slack [1/m]
    q_slip_slack: float = 1e3  # quadratic weight of the slip-angle limit's slack [1/rad^2]
    car_half_width_m: float = 0.015  # model.json car_w / 2
    margin_m: float = 0.02  # kept between the car's edge and the track's edge
    duty_min: float = -0.1  # bounds.json
    duty_max: float = 1.0
    steering_max_rad: float = 0.35
    progress_speed_max_mps: float = 4.0
    duty_rate_max_per_s: float = 15.0
    steering_rate_max_rad_s: float = 15.0
    slip_angle_margin: float = 0.8  # share of the tyres' linear range (F_max / C) planned with
    max_iter: int = 400  # OSQP iterations per solve
    sqp_iterations_cold: int = 3  # iterations of the first solve, from the centre-line guess
    failures_before_neutral: int = 3  # failed solves in a row served by the shifted plan
    # a late controller (control/pacing.py, bench/mpc_late.py)
    solve_budget_share: float = 0.5  # a solve may take this share of the time between solves
    max_solve_interval: int = 3  # periods between solves at most; the plan is played between
    caution_per_period: float = 0.15  # caution given up per period of loop delay beyond 0.5
    caution_min: float = 0.6  # the least share of the slip-angle limits planned with
    # a lost car (control/recovery.py): the track driver brings it back to the line
    recovery_enabled: bool = True
    recovery_slow_mps: float = 0.3  # slower than this for recovery_slow_for_s: a stall
    recovery_slow_for_s: float = 0.4
    recovery_heading_rad: float = 1.6  # heading this far from the track's: lost
    recovery_exit_speed_mps: float = 0.6  # handed back to the MPC once this fast,
    recovery_exit_heading_rad: float = 0.3  # this close to the track's heading
    recovery_exit_lateral_share: float = 0.6  # and this close to the line (share of half width)
    recovery_speed_mps: float = 0.8  # the track driver's top speed while recovering

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f"mpc.{f.name} must be a finite number, got {v!r}")
        positive = ("horizon_steps", "ts_s", "substeps", "q_lag", "car_half_width_m",
                    "progress_speed_max_mps", "duty_rate_max_per_s", "steering_rate_max_rad_s",
                    "slip_angle_margin", "max_iter", "sqp_iterations_cold",
                    "failures_before_neutral", "steering_max_rad", "max_solve_interval",
                    "recovery_slow_for_s", "recovery_heading_rad", "recovery_exit_speed_mps",
                    "recovery_exit_heading_rad", "recovery_exit_lateral_share",
                    "recovery_speed_mps")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"mpc.{name} must be > 0, got {getattr(self, name)}")
        for f in dataclasses.fields(self):
            if f.name.startswith(("q_", "r_", "l_")) and getattr(self, f.name) < 0:
                raise ValueError(f"mpc.{f.name} must be >= 0")
        for name in ("solve_budget_share", "caution_min"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"mpc.{name} must be in (0, 1], got {getattr(self, name)}")
        if self.caution_per_period < 0:
            raise ValueError("mpc.caution_per_period must be >= 0")
        if self.recovery_slow_mps < 0:
            raise ValueError("mpc.recovery_slow_mps must be >= 0")
        if not self.duty_min < self.duty_max:
            raise ValueError("mpc.duty_min must be below mpc.duty_max")
        if not 1 <= self.horizon_steps <= 200:
            raise ValueError("mpc.horizon_steps must be in 1..200")

    @property
    def recovery(self) -> RecoveryConfig:
        return RecoveryConfig(**{f.name: getattr(self, f"recovery_{f.name}")
                                 for f in dataclasses.fields(RecoveryConfig)})

    @classmethod
    def from_flat(cls, flat: dict) -> MpccConfig:
        """From `mpc.<field>` keys (others ignored); ints where the field is an int."""
        kw = {}
        for f in dataclasses.fields(cls):
            key = f"mpc.{f.name}"
            if key in flat:
                v = flat[key]
                if isinstance(v, str):
                    v = float(v)  # YAML 1.1 reads 1e5 as a string
                kw[f.name] = int(v) if isinstance(f.default, int) else float(v)
        return cls(**kw)


@dataclass
class MpccSolution:
    ok: bool
    command: tuple[float, float]  # (D, delta) to apply now
    x: np.ndarray  # [N+1, NS] planned states
    u: np.ndarray  # [N, NI] planned inputs
    status: str
    solve_s: float
    iterations: int
    shifted: bool = False  # the previous plan, shifted, because this solve failed
    neutral: bool = False  # too many failures in a row: neutral command


@dataclass
class _Guess:
    x: np.ndarray
    u: np.ndarray


@dataclass
class Mpcc:
    """The controller: `solve(x, s)` per period, with x the estimated car state (at the time
    the command will act) and s the car's progress on the centre line (continuous over laps)."""

    model: SingleTrackModel
    track: Track
    config: MpccConfig = field(default_factory=MpccConfig)

    def __post_init__(self) -> None:
        c, p = self.config, self.model.params
        self.n = c.horizon_steps
        self.alpha_f_max = c.slip_angle_margin * (p.tyres.saturation_force_front_n
                                                  / p.tyres.cornering_stiffness_front_n_per_rad)
        self.alpha_r_max = c.slip_angle_margin * (p.tyres.saturation_force_rear_n
                                                  / p.tyres.cornering_stiffness_rear_n_per_rad)
        self._xy_next = np.roll(self.track.xy, -1, axis=0)
        self._build_pattern()
        self._solver: osqp.OSQP | None = None
        self._guess: _Guess | None = None
        self.u_last = np.array([0.0, 0.0, 0.0])
        self.failures = 0
        self.failures_total = 0
        self.solves = 0
        # (0, 1]: the share of the slip-angle limits and of the progress speed bound planned
        # with; below 1 the plan keeps away from the tyres' limit (a late controller's commands
        # act on a car that has moved on)
        self.caution = 1.0

    # -- indices ---------------------------------------------------------------------------------
    def _xi(self, k: int) -> int:
        return k * NS

    def _ui(self, k: int) -> int:
        return (self.n + 1) * NS + k * NI

    def _si(self, k: int) -> int:  # slack of the track constraint at stage k+1
        return (self.n + 1) * NS + self.n * NI + k

    def _ai(self, k: int) -> int:  # slack of the slip-angle limits at stage k+1
        return (self.n + 1) * NS + self.n * NI + self.n + k

    @property
    def n_var(self) -> int:
        return (self.n + 1) * NS + self.n * NI + 2 * self.n

    # -- the QP's fixed sparsity -----------------------------------------------------------------
    def _build_pattern(self) -> None:
        """Every entry that any step may write, so OSQP's factorisation pattern never changes.
        Each group of constraint rows records where its values sit in the COO arrays, so a
        step fills them with a few vector assignments; constant values are filled here."""
        n, nv = self.n, self.n_var
        coo = _Coo()
        coo.rows(self._xi(0) + np.arange(NS)[:, None], 1.0)  # x_0 = x(now)
        self._dyn_row = coo.n_rows
        k = np.arange(n)[:, None, None]
        i = np.arange(NS)[None, :, None]
        # x_{k+1} - A x_k - B u_k = c: per row, x_{k+1,i}, then x_k (NS), then u_k (NI)
        cols = np.concatenate([np.broadcast_to(self._xi(k + 1) + i, (n, NS, 1)),
                               np.broadcast_to(self._xi(k) + np.arange(NS), (n, NS, NS)),
                               np.broadcast_to(self._ui(k) + np.arange(NI), (n, NS, NI))],
                              axis=2)
        self._dyn_vals = coo.rows(cols.reshape(n * NS, -1))
        self._track_row = coo.n_rows  # st X - ct Y +- slack within ec0 -+ w: two rows a stage
        kk = np.arange(n)[:, None]
        track_cols = np.stack([self._xi(kk + 1) + 0, self._xi(kk + 1) + 2, self._si(kk)], -1)
        self._track_vals = coo.rows(np.repeat(track_cols, 2, axis=1).reshape(2 * n, 3))
        self._slip_row = coo.n_rows  # |alpha_f|, |alpha_r| <= max + slack: four rows a stage
        slip_cols = np.stack([self._xi(kk + 1) + 1, self._xi(kk + 1) + 3, self._xi(kk + 1) + 5,
                              self._ui(kk) + 1, self._ai(kk)], -1)
        self._slip_vals = coo.rows(np.repeat(slip_cols, 4, axis=1).reshape(4 * n, 5))
        self._rate_row = coo.n_rows  # u_k - u_{k-1} (u_{-1}: the last command, in the bounds)
        j = np.arange(NI)
        coo.rows((self._ui(0) + j)[:, None], 1.0)
        if n > 1:
            prev = self._ui(np.arange(n - 1)[:, None]) + j
            rate_cols = np.stack([prev + NI, prev], -1).reshape(-1, 2)
            coo.rows(rate_cols, np.array([1.0, -1.0]))
        self._bound_row = coo.n_rows  # input bounds, then slacks >= 0
        coo.rows((self._ui(0) + np.arange(n * NI))[:, None], 1.0)
        coo.rows((self._si(0) + np.arange(2 * n))[:, None], 1.0)
        self.n_con = coo.n_rows
        self._a_shape = (self.n_con, nv)
        self._a_vals = coo.values
        self._a_indices, self._a_indptr, self._a_perm = coo.csc(self._a_shape)
        c = self.config
        rate = np.array([c.duty_rate_max_per_s, c.steering_rate_max_rad_s, 1e3]) * c.ts_s
        self._lo, self._hi = np.zeros(self.n_con), np.zeros(self.n_con)
        r = self._rate_row + NI
        self._lo[r:self._bound_row] = -np.tile(rate, n - 1)
        self._hi[r:self._bound_row] = np.tile(rate, n - 1)
        self._rate0 = rate
        ulo = np.array([c.duty_min, -c.steering_max_rad, 0.0])
        uhi = np.array([c.duty_max, c.steering_max_rad, c.progress_speed_max_mps])
        r = self._bound_row
        self._lo[r:r + n * NI], self._hi[r:r + n * NI] = np.tile(ulo, n), np.tile(uhi, n)
        self._lo[r + n * NI:], self._hi[r + n * NI:] = 0.0, np.inf
        # P (upper triangle): per stage the errors couple X, Y, s; the rates couple u_k, u_{k-1}
        pc = _Coo()
        e = np.array([0, 2, S_IDX])
        iu, ju = np.triu_indices(3)
        ek = self._xi(kk + 1)
        self._p_err = pc.pairs(ek + e[iu], ek + e[ju])
        rr = np.array([c.r_duty_rate, c.r_steering_rate, c.r_progress_rate])
        diag = np.tile(4.0 * rr, n)  # (u_k - u_{k-1})^2 twice, u_{N-1} once
        diag[-NI:] = 2.0 * rr
        pc.pairs(self._ui(0) + np.arange(n * NI), self._ui(0) + np.arange(n * NI), diag)
        if n > 1:
            u_prev = self._ui(0) + np.arange((n - 1) * NI)
            pc.pairs(u_prev, u_prev + NI, np.tile(-2.0 * rr, n - 1))
        pc.pairs(self._si(0) + np.arange(n), self._si(0) + np.arange(n), 2.0 * c.q_slack)
        pc.pairs(self._ai(0) + np.arange(n), self._ai(0) + np.arange(n), 2.0 * c.q_slip_slack)
        self._p_vals = pc.values
        self._p_indices, self._p_indptr, self._p_perm = pc.csc((nv, nv))
        self._q = np.zeros(nv)
        self._q[self._ui(0) + 2:self._si(0):NI] = -c.q_progress * c.ts_s
        self._q[self._si(0):self._si(0) + n] = c.l_slack
        self._rr = rr

    # -- the model -------------------------------------------------------------------------------
    def _discrete(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
        """Euler sub-steps over Ts from each stage's x [K, NS] with u [K, NI] = [D, delta, vs]:
        x+ [K, NS] and the Jacobians A = dx+/dx [K, NS, NS], B = dx+/du [K, NS, NI]."""
        c = self.config
        h = c.ts_s / c.substeps
        k = len(x)
        cur, steer = x[:, :NX].copy(), u[:, :2]
        # the first sub-step starts the product (one sub-step, the default, is all of it)
        xdot, a, b = self.model.linearise_many(cur, steer)
        ad, bd = _EYE6 + h * a, h * b
        cur += h * xdot
        for _ in range(c.substeps - 1):
            xdot, a, b = self.model.linearise_many(cur, steer)
            j = _EYE6 + h * a
            ad, bd = j @ ad, j @ bd + h * b
            cur += h * xdot
        A = np.zeros((k, NS, NS))
        A[:, :NX, :NX] = ad
        A[:, S_IDX, S_IDX] = 1.0
        B = np.zeros((k, NS, NI))
        B[:, :NX, :2] = bd
        B[:, S_IDX, 2] = c.ts_s
        x1 = np.empty((k, NS))
        x1[:, :NX] = cur
        x1[:, S_IDX] = x[:, S_IDX] + c.ts_s * u[:, 2]
        return x1, A, B

    def _slip_angles(self, x: np.ndarray, delta: np.ndarray):
        """Slip angles (thesis eqs. 3.2, 3.3) of the stages x [K, NS] with steering delta [K],
        and their gradients in (vx, vy, r, delta), as arrays [K] and [K, 4]."""
        m = self.model
        vx, vy, r = x[:, 1], x[:, 3], x[:, 5]
        s = np.maximum(np.abs(vx), m.vx_min)
        ds = np.where(vx > m.vx_min, 1.0, np.where(vx < -m.vx_min, -1.0, 0.0))
        nf, nr = vy + m.lf * r, m.lr * r - vy
        df, dr = 1.0 / (s * s + nf * nf), 1.0 / (s * s + nr * nr)
        af = delta - np.arctan2(nf, s)
        ar = np.arctan2(nr, s)
        one, zero = np.ones_like(vx), np.zeros_like(vx)
        gf = np.stack([nf * df * ds, -s * df, -m.lf * s * df, one], -1)
        gr = np.stack([-nr * dr * ds, -s * dr, m.lr * s * dr, zero], -1)
        return af, gf, ar, gr

    def _reference(self, s: np.ndarray):
        """Centre-line point, heading and usable half width at the progress values s."""
        t = self.track
        sm = np.mod(s, t.length)
        i = np.searchsorted(t.s, sm, side="right") - 1
        f = (sm - t.s[i]) / t.seg_len[i]
        p = t.xy[i] + f[:, None] * (self._xy_next[i] - t.xy[i])
        c = self.config
        w = np.maximum(t.half_width[i] - c.car_half_width_m - c.margin_m, 0.02)
        return p[:, 0], p[:, 1], t.heading[i], w

    # -- the guess -------------------------------------------------------------------------------
    def _centre_line_guess(self, x0: np.ndarray, s0: float) -> _Guess:
        """Drive the centre line at the current speed (at least 0.5 m/s)."""
        c, n = self.config, self.n
        v = max(float(x0[1]), 0.5)
        s = s0 + np.arange(n + 1) * c.ts_s * v
        px, py, th, _ = self._reference(s)
        psi = float(x0[4]) + np.cumsum(np.concatenate(
            [[wrap(th[0] - float(x0[4]))], [wrap(d) for d in np.diff(th)]]))
        kappa = np.array([self.track.curvature_at(sv) for sv in s])
        xs = np.stack([px, np.full(n + 1, v), py, np.zeros(n + 1), psi, v * kappa, s], -1)
        us = np.stack([np.full(n, 0.3), np.arctan((self.model.lf + self.model.lr) * kappa[:n]),
                       np.full(n, v)], -1)
        xs[0, :NX] = x0[:NX]
        xs[0, S_IDX] = s0
        return _Guess(xs, us)

    # -- one QP ----------------------------------------------------------------------------------
    def _qp(self, x0: np.ndarray, g: _Guess):
        c, n = self.config, self.n
        vals, lo, hi = self._a_vals, self._lo, self._hi
        lo[:NS] = hi[:NS] = x0
        blocks = np.empty((n, NS, 1 + NS + NI))
        blocks[:, :, 0] = 1.0
        x1, A, B = self._discrete(g.x[:n], g.u)
        blocks[:, :, 1:1 + NS] = -A
        blocks[:, :, 1 + NS:] = -B
        r = self._dyn_row
        lo[r:r + n * NS] = hi[r:r + n * NS] = (
            x1 - np.einsum("kij,kj->ki", A, g.x[:n]) - np.einsum("kij,kj->ki", B, g.u)).ravel()
        vals[self._dyn_vals] = blocks.ravel()
        # the track: e_c = st (X - px) - ct (Y - py) within +-w
        sk = g.x[1:, S_IDX]
        px, py, th, w = self._reference(sk)
        st, ct = np.sin(th), np.cos(th)
        ec0 = st * px - ct * py
        vals[self._track_vals] = np.stack([st, -ct, np.ones(n), st, -ct, -np.ones(n)],
                                          -1).ravel()
        r = self._track_row
        lo[r:r + 2 * n:2], hi[r:r + 2 * n:2] = ec0 - w, np.inf
        lo[r + 1:r + 2 * n:2], hi[r + 1:r + 2 * n:2] = -np.inf, ec0 + w
        # the tyres' linear range, linearised: grad . (vx, vy, r, delta) + lin0
        xk, dk = g.x[1:], g.u[:, 1]
        af, gf, ar, gr = self._slip_angles(xk, dk)
        z = np.stack([xk[:, 1], xk[:, 3], xk[:, 5], dk], -1)
        lf0, lr0 = af - np.sum(gf * z, -1), ar - np.sum(gr * z, -1)
        ones = np.ones((n, 1))
        vals[self._slip_vals] = np.concatenate(
            [gf, ones, gf, -ones, gr, ones, gr, -ones], -1).ravel()
        r = self._slip_row
        fmax, rmax = self.caution * self.alpha_f_max, self.caution * self.alpha_r_max
        lo[r:r + 4 * n:4], hi[r:r + 4 * n:4] = -fmax - lf0, np.inf
        lo[r + 1:r + 4 * n:4], hi[r + 1:r + 4 * n:4] = -np.inf, fmax - lf0
        lo[r + 2:r + 4 * n:4], hi[r + 2:r + 4 * n:4] = -rmax - lr0, np.inf
        lo[r + 3:r + 4 * n:4], hi[r + 3:r + 4 * n:4] = -np.inf, rmax - lr0
        r = self._rate_row
        lo[r:r + NI], hi[r:r + NI] = self.u_last - self._rate0, self.u_last + self._rate0
        r = self._bound_row + 2
        hi[r:r + n * NI:NI] = self.caution * c.progress_speed_max_mps
        # cost: 1/2 z' P z + q' z. e_c = gc.(X, Y, s) + hc, e_l = gl.(X, Y, s) + hl
        zero, one = np.zeros(n), np.ones(n)
        gc = np.stack([st, -ct, zero], -1)
        gl = np.stack([-ct, -st, one], -1)
        hc, hl = -ec0, ct * px + st * py - sk
        iu, ju = _IU3, _JU3
        pvals = self._p_vals
        pvals[self._p_err] = (2.0 * (c.q_contour * gc[:, iu] * gc[:, ju]
                                     + c.q_lag * gl[:, iu] * gl[:, ju])).ravel()
        q = self._q.copy()
        e = self._xi(np.arange(n)[:, None] + 1) + np.array([0, 2, S_IDX])
        q[e] += 2.0 * (c.q_contour * gc * hc[:, None] + c.q_lag * gl * hl[:, None])
        q[self._ui(0):self._ui(0) + NI] += -2.0 * self._rr * self.u_last
        return pvals[self._p_perm], q, vals[self._a_perm], lo, hi

    def solve(self, x: np.ndarray, s: float, periods: int = 1) -> MpccSolution:
        """The command for now, from the state x (6) at progress s; `periods`: control
        periods since the last solve (a late one shifts the plan further)."""
        t0 = time.perf_counter()
        c = self.config
        x0 = np.empty(NS)
        x0[:NX] = x[:NX]
        x0[S_IDX] = s
        for _ in range(min(max(periods, 1), self.n) - 1):
            if self._guess is not None:
                self._guess = self._shift(self._guess)
        cold = self._guess is None
        if not cold:  # a wrapped yaw (from a message) continues the plan's continuous one
            x0[4] = self._guess.x[0, 4] + wrap(x0[4] - self._guess.x[0, 4])
        g = self._centre_line_guess(x0, s) if cold else self._guess
        g.x[0] = x0
        iters = c.sqp_iterations_cold if cold else 1
        res = None
        its = 0
        for _ in range(iters):
            p_data, q, a_data, lo, hi = self._qp(x0, g)
            if self._solver is None:
                self._solver = osqp.OSQP()
                self._solver.setup(
                    sparse.csc_matrix((p_data, self._p_indices, self._p_indptr),
                                      shape=(self.n_var, self.n_var)),
                    q, sparse.csc_matrix((a_data, self._a_indices, self._a_indptr),
                                         shape=self._a_shape), lo, hi,
                    verbose=False, warm_starting=True, polishing=False,
                    max_iter=c.max_iter, eps_abs=1e-3, eps_rel=1e-3)
            else:
                self._solver.update(q=q, l=lo, u=hi, Px=p_data, Ax=a_data)
            res = self._solver.solve(raise_error=False)  # a failure is handled below
            its += int(res.info.iter)
            if res.info.status == "interrupted":
                # OSQP catches SIGINT during a solve and swallows it: pass it on to the
                # process's own handler (a node's shutdown)
                os.kill(os.getpid(), signal.SIGINT)
            if res.info.status not in ("solved", "solved inaccurate"):
                break
            z = res.x
            g = self._unpack(z, x0)
        self.solves += 1
        ok = res is not None and res.info.status in ("solved", "solved inaccurate")
        if ok:
            self.failures = 0
            self._guess = self._shift(g)
            self.u_last = g.u[0].copy()
            return MpccSolution(True, (float(g.u[0, 0]), float(g.u[0, 1])), g.x, g.u,
                                res.info.status, time.perf_counter() - t0, its)
        self.failures += 1
        self.failures_total += 1
        status = res.info.status if res is not None else "not run"
        if self._guess is not None and self.failures < c.failures_before_neutral:
            prev = self._guess
            self._guess = self._shift(prev)
            self.u_last = prev.u[0].copy()
            return MpccSolution(False, (float(prev.u[0, 0]), float(prev.u[0, 1])), prev.x,
                                prev.u, status, time.perf_counter() - t0, its, shifted=True)
        self.reset()
        return MpccSolution(False, (0.0, 0.0), g.x, g.u, status, time.perf_counter() - t0,
                            its, neutral=True)

    @property
    def cold(self) -> bool:
        """The next solve starts from the centre line (and iterates more)."""
        return self._guess is None

    def reset(self) -> None:
        """Forget the plan: the next solve starts from the centre line (an estimator restart)."""
        self._guess = None
        self.u_last = np.array([0.0, 0.0, 0.0])
        self.failures = 0

    def _unpack(self, z: np.ndarray, x0: np.ndarray) -> _Guess:
        n = self.n
        xs = z[: (n + 1) * NS].reshape(n + 1, NS).copy()
        us = z[(n + 1) * NS:(n + 1) * NS + n * NI].reshape(n, NI).copy()
        xs[0] = x0
        return _Guess(xs, us)

    def _shift(self, g: _Guess) -> _Guess:
        """The plan one step on: the last stage extrapolated by the model."""
        xs = np.vstack([g.x[1:], g.x[-1:]])
        us = np.vstack([g.u[1:], g.u[-1:]])
        xs[-1:], _, _ = self._discrete(g.x[-1:], g.u[-1:])
        return _Guess(xs, us)


_EYE6 = np.eye(NX)
_IU3, _JU3 = np.triu_indices(3)  # the upper triangle of the (X, Y, s) error block


class _Coo:
    """A sparse matrix's entries in the order a step writes them, and its CSC form."""

    def __init__(self) -> None:
        self._r: list[np.ndarray] = []
        self._c: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self.n_rows = 0
        self.count = 0

    def rows(self, cols: np.ndarray, values=0.0) -> np.ndarray:
        """One new row per row of cols [R, K]; returns the entries' positions."""
        cols = np.asarray(cols)
        r = np.repeat(self.n_rows + np.arange(cols.shape[0]), cols.shape[1])
        self.n_rows += cols.shape[0]
        return self._add(r, cols.ravel(), np.broadcast_to(values, cols.shape).ravel())

    def pairs(self, rows, cols, values=0.0) -> np.ndarray:
        rows, cols = np.asarray(rows).ravel(), np.asarray(cols).ravel()
        return self._add(rows, cols, np.broadcast_to(values, rows.shape).ravel())

    def _add(self, r, c, v) -> np.ndarray:
        self._r.append(r)
        self._c.append(c)
        self._v.append(np.array(v, float))
        idx = self.count + np.arange(len(r))
        self.count += len(r)
        return idx

    @property
    def values(self) -> np.ndarray:
        if not hasattr(self, "_values"):
            self._values = np.concatenate(self._v)
        return self._values

    def csc(self, shape) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(indices, indptr, perm): CSC data = values[perm]."""
        r, c = np.concatenate(self._r), np.concatenate(self._c)
        probe = sparse.csc_matrix((np.arange(1.0, len(r) + 1.0), (r, c)), shape=shape)
        if probe.nnz != len(r):
            raise ValueError("duplicate entries in the QP pattern")
        return probe.indices, probe.indptr, probe.data.astype(int) - 1


@dataclass
class MpccDriver:
    """The MPCC as a driver of the closed-loop test and the node: `command(t, x)` every
    frame, a new solve once per control period (the command held between), and the car's
    progress `s` along the centre line, continuous over laps. While the car is lost
    (`recovery`), the track driver's command instead."""

    mpcc: Mpcc
    s: float = 0.0
    last: MpccSolution | None = None
    period_s: float | None = None  # between solves in command(); None: the config's ts_s
    lookahead_s: float = 0.0  # the state is predicted this far ahead before a solve [s]
    play_plan: bool = True  # between solves: the plan's later inputs (False: the first held)
    solve_times: list[float] = field(default_factory=list)  # [s], one per solve
    recovery: Recovery | None = None  # None: from the MPC's config
    _t_solve: float = -math.inf
    _hint: int | None = None
    _started: bool = False

    def __post_init__(self) -> None:
        if self.recovery is None:
            m = self.mpcc
            self.recovery = Recovery(m.track, m.model.params, m.config.recovery)

    def progress(self, x: np.ndarray) -> float:
        p = self.mpcc.track.project(float(x[0]), float(x[2]), self._hint)
        self._hint = p.index
        length = self.mpcc.track.length
        if not self._started:  # just behind the start line is a small negative progress
            self.s = p.s if p.s <= 0.5 * length else p.s - length
            self._started = True
        else:
            self.s += (p.s - self.s + 0.5 * length) % length - 0.5 * length
        return self.s

    def forget_position(self) -> None:
        """The next progress comes from a search of the whole track (the car may be anywhere
        after an estimator restart); the progress stays continuous."""
        self._hint = None

    def command(self, t: float, x, slip_rear: float | None = None) -> tuple[float, float]:
        """A new solve once a period has passed since the last one, else the plan's input for t
        (the first input, while solves are Ts apart)."""
        x = np.asarray(x, float)
        u = self.recover(t, x)
        if u is not None:
            return u
        ts = self.mpcc.config.ts_s
        period = self.period_s or ts
        if self.last is not None and t - self._t_solve < period - 1e-6:
            self.progress(np.asarray(x, float))
            return self.planned(t)
        periods = 1 if self.last is None else max(1, round(period / ts))
        return self.step(x, periods, self.lookahead_s, t).command

    def recover(self, t: float, x: np.ndarray) -> tuple[float, float] | None:
        """The recovery driver's command while the car is lost (control/recovery.py), else
        None. Entering or leaving recovery drops the plan: the MPC starts again cold."""
        rec = self.recovery
        was = rec.active
        lost = rec.update(t, x)
        if lost != was:
            self.mpcc.reset()
            self.last = None
        if not lost:
            return None
        self.progress(x)  # continuous over the recovery
        return rec.command(t, x)

    def planned(self, t: float, offset_s: float = 0.0, hold_s: float = 0.0
                ) -> tuple[float, float]:
        """The last plan's input for a command sent at t and held for hold_s: between solves
        further apart than Ts the car gets the plan's later inputs rather than the first one
        held. offset_s: how much later than the solve's start the plan's stage 0 acts,
        beyond what a command sent at t waits (a node's solve time)."""
        sol = self.last
        if sol is None or not sol.ok or not self.play_plan:
            return sol.command if sol is not None else (0.0, 0.0)
        mid = t - self._t_solve - offset_s + 0.5 * hold_s  # the plan's time mid-hold
        k = math.floor(mid / self.mpcc.config.ts_s + 1e-9)
        u = sol.u[min(max(k, 0), len(sol.u) - 1)]
        return float(u[0]), float(u[1])

    def step(self, x, periods: int = 1, ahead_s: float = 0.0,
             t: float | None = None) -> MpccSolution:
        """Solve now (a node's timer keeps the period itself); periods since the last solve.
        ahead_s: the state x is predicted that far, with the last command, to when the
        command will act. t: the solve's time, for planned()."""
        x = np.asarray(x, float)
        if t is not None:
            self._t_solve = t
        if ahead_s > 0.0:
            u = np.array(self.last.command if self.last is not None else (0.0, 0.0))
            x = self.mpcc.model.step(x, u, ahead_s, max(1, math.ceil(ahead_s / 0.01)))
        self.last = self.mpcc.solve(x, self.progress(x), periods)
        self.solve_times.append(self.last.solve_s)
        return self.last
