#!/usr/bin/python3
"""SciPy peer of flywheel's angle-domain forward simulator (benchmarks only).

Reads the resolved model written by

    build/flywheel simulate configs/d12_simple.json --export-model FILE

and integrates ONE cycle, theta_e in [0, 4 pi], from the exported periodic initial
state y0 with scipy.integrate.solve_ivp, using the same equations as
model/engine_impl.h (AngleRhs / Accelerations):

  independent variable  theta_e, the encoder body's angle
  state                 q_i = theta_i - rho_i theta_e (every mass but the encoder),
                        omega_i (every mass), time t           (layout of model/engine.h)
  dy/dtheta_e           [(omega_i - rho_i omega_e)/omega_e, domega_i/omega_e, 1/omega_e]
  domega_i              tau_i / J_i(theta)
  tau_i                 -c_abs_i omega_i  (c_abs already multiplied by the friction scale)
                        - T_L on the load mass
                        - sum over elements of the element torque T = k D + c dD,
                          D = theta_from - g theta_to, acting -T on from, +g T on to
                          (frame_to: D = theta_from/g - theta_to, -T/g on from, +T on to)
                        + per cylinder on mass i, phi = theta_i - phase:
                          area s'(phi) p_g - m_a s'(phi) s''(phi) omega_i^2,
                          p_g = scale p_ref(phi - shift) + offset - p_crankcase
  J_i(theta)            J_i + sum over its cylinders (m_b r^2 + m_a s'(phi)^2)

The right-hand side and the analytic Jacobian are vectorised in NumPy: no Python
loop over masses, elements or cylinders per call; the periodic cubic Hermite
pressure traces are evaluated for all cylinders at once with one np.searchsorted
over the concatenated knots of every trace.

It checks matched accuracy against the C++ trace stored in the export
(reference_theta / reference_encoder_speed): max |d speed| in rpm over that grid.
  1. same settings as CVODES (exported rtol, the SolverOptions atol, at most 1 deg
     per step) for LSODA, BDF, Radau (analytic and finite-difference Jacobian),
     DOP853, RK45: every run that agrees to --tol-rpm is timed (best of --repeats,
     wall and CPU time), the fastest by CPU time is reported;
  2. loosened: rtol and atol x10, x100, ... with and without the step cap, while the
     speed stays within --tol-rpm; the fastest such run is "fastest_passing".
The timed runs have no output grid (BM_Cycle writes none); solve_ivp's steps do not
depend on t_eval, so the accuracy check of the same configuration applies. The last
line of stdout is one JSON object with the figures; the log goes to stderr.

Run with Debian's /usr/bin/python3 (python3-scipy, python3-numpy).
"""

import argparse
import json
import math
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

RPM = 30.0 / math.pi
CYCLE = 4.0 * math.pi

# SolverOptions defaults of model/simulator.h (absolute tolerances are not in the export).
ATOL_ANGLE = 1e-10  # [rad]
ATOL_SPEED = 1e-7   # [rad/s]
ATOL_TIME = 1e-11   # [s]
MAX_STEP = math.pi / 180.0  # CVodeSetMaxStep in model/simulator.cc: 1 deg of encoder angle

# Export keys of model extensions this peer does not implement; a non-null value aborts.
UNSUPPORTED_KEYS = ("sensor_offset", "aux_torques", "friction", "conrod", "rod_dj")


class Model:
    """The exported model, with everything the RHS needs precomputed as arrays."""

    def __init__(self, j):
        for key in UNSUPPORTED_KEYS:
            v = j.get(key)
            if v not in (None, 0, 0.0, [], {}):
                raise SystemExit(f"peer_scipy: export has '{key}' = {v!r}; "
                                 "this peer implements only the base model")
        masses = j["masses"]
        n = len(masses)
        self.n = n
        self.enc = int(j["encoder_mass"])
        self.load = int(j["load_mass"])
        self.rho = np.array([m["rho"] for m in masses], dtype=float)
        self.J0 = np.array([m["J"] for m in masses], dtype=float)
        self.cabs = np.array([m["c_abs"] for m in masses], dtype=float)
        qi = np.array([m["q_index"] for m in masses], dtype=int)
        wi = np.array([m["omega_index"] for m in masses], dtype=int)
        self.nonenc = np.nonzero(qi >= 0)[0]        # masses with a q state
        self.qpos = qi[self.nonenc]                 # their q positions in y
        self.wpos = wi                              # omega positions in y
        self.tidx = int(j["time_index"])
        assert self.tidx == 2 * n - 1 and len(self.nonenc) == n - 1
        # omega block is contiguous in the engine.h layout: use a slice (a view).
        assert np.array_equal(wi, np.arange(n - 1, 2 * n - 1))
        self.wsl = slice(n - 1, 2 * n - 1)
        self.tl = np.zeros(n)
        self.tl[self.load] = float(j["load_torque"])

        # Elements: incidence B (ne x N), D = B theta; torque on masses = -B^T T.
        # Assembled once into K = B^T diag(k) B and C = B^T diag(c) B, which is the
        # element loop of engine_impl.h summed (identical up to rounding).
        els = j["elements"]
        ne = len(els)
        B = np.zeros((ne, n))
        for e, el in enumerate(els):  # setup only, not in the RHS
            if el.get("law", "linear") not in ("linear", 0) or el.get("k2", 0) or el.get("c2", 0):
                raise SystemExit(f"peer_scipy: element {e} is not linear; this peer implements "
                                 "only the linear element law")
            # Deflection in the element's frame (engine_impl.h): from's frame
            # D = theta_from - g theta_to; to's frame (frame_to) D = theta_from/g - theta_to;
            # torque -a T on from, +b T on to with a = dD/dtheta_from, b = -dD/dtheta_to.
            g = float(el["ratio"])
            a, b = (1.0 / g, 1.0) if el.get("frame_to", False) else (1.0, g)
            B[e, el["from"]] += a
            B[e, el["to"]] -= b
        k = np.array([el["k"] for el in els], dtype=float)
        c = np.array([el["c"] for el in els], dtype=float)
        self.K = B.T @ (k[:, None] * B)
        self.C = B.T @ (c[:, None] * B)
        # tau_lin = -(c_abs omega) - K theta - C omega = -KC @ [theta; omega]
        self.KC = np.hstack([self.K, self.C + np.diag(self.cabs)])

        cyl = j.get("cylinders", [])
        self.nc = len(cyl)
        if self.nc:
            g = j["geometry"]
            self.r, self.l, self.area = g["r"], g["l"], g["area"]
            self.m_a, self.m_b = g["m_a"], g["m_b"]
            self.lam = self.r / self.l
            self.lam2 = self.lam * self.lam
            self.mbr2 = self.m_b * self.r * self.r
            self.cm = np.array([cy["mass"] for cy in cyl], dtype=int)
            self.phase = np.array([cy["phase"] for cy in cyl], dtype=float)
            self.scale = np.array([cy["scale"] for cy in cyl], dtype=float)
            self.poff = np.array([cy["offset"] for cy in cyl], dtype=float) - float(j["crankcase_pressure"])
            self.shift = np.array([cy["shift"] for cy in cyl], dtype=float)
            tr_of = np.array([cy["trace"] for cy in cyl], dtype=int)
            # Cylinder -> mass summation matrix (N x nc).
            self.S = np.zeros((n, self.nc))
            self.S[self.cm, np.arange(self.nc)] = 1.0
            self._setup_traces(j["traces"], tr_of)
        self._setup_fast()

    def _setup_traces(self, traces, tr_of):
        """Concatenate every trace's intervals, extended by one period-wrapped
        interval on each side, into flat arrays; cylinder c searches with the key
        x + offset[trace], offset = trace * 2 period, so one searchsorted serves all."""
        periods = {t["period"] for t in traces}
        assert len(periods) == 1, "all traces must share one period"
        self.period = periods.pop()
        big = 2.0 * self.period
        keys, x0, h, y0, y1, d0, d1 = [], [], [], [], [], [], []
        for ti, t in enumerate(traces):
            x = np.asarray(t["x"], float)
            y = np.asarray(t["y"], float)
            d = np.asarray(t["d"], float)
            P = self.period
            # knots: x_{n-1}-P, x_0..x_{n-1}, x_0+P  -> intervals between consecutive knots
            xe = np.concatenate([[x[-1] - P], x, [x[0] + P]])
            ye = np.concatenate([[y[-1]], y, [y[0]]])
            de = np.concatenate([[d[-1]], d, [d[0]]])
            keys.append(xe[:-1] + ti * big)   # interval left ends, offset per trace
            x0.append(xe[:-1])
            h.append(np.diff(xe))
            y0.append(ye[:-1]); y1.append(ye[1:])
            d0.append(de[:-1]); d1.append(de[1:])
        cat = np.concatenate
        self.hkey = cat(keys)
        self.hx0, self.hh = cat(x0), cat(h)
        self.hy0, self.hy1 = cat(y0), cat(y1)
        self.hd0, self.hd1 = cat(d0), cat(d1)
        self.hhd0, self.hhd1 = self.hh * self.hd0, self.hh * self.hd1
        self.koff = tr_of * big

    # ---- pieces shared by rhs and jac -------------------------------------------
    def _state(self, th, y):
        theta = self.rho * th
        theta[self.nonenc] += y[self.qpos]
        return theta, y[self.wsl]

    def _pressure(self, x, want_slope=False):
        P = self.period
        xr = np.fmod(x, P)
        xr += P * (xr < 0.0)
        k = np.searchsorted(self.hkey, xr + self.koff, side="right") - 1
        h = self.hh[k]
        t = (xr - self.hx0[k]) / h
        t2 = t * t
        t3 = t2 * t
        y0, y1 = self.hy0[k], self.hy1[k]
        v = ((2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + t) * self.hhd0[k]
             + (3 * t2 - 2 * t3) * y1 + (t3 - t2) * self.hhd1[k])
        if not want_slope:
            return v, None
        s = ((6 * t2 - 6 * t) * (y0 - y1) / h + (3 * t2 - 4 * t + 1) * self.hd0[k]
             + (3 * t2 - 2 * t) * self.hd1[k])
        return v, s

    def _kin(self, phi, third=False):
        r, lam, lam2 = self.r, self.lam, self.lam2
        sn, cs = np.sin(phi), np.cos(phi)
        sn2 = sn * sn
        w = 1.0 - lam2 * sn2
        rw = np.sqrt(w)
        ds = r * sn * (1.0 + lam * cs / rw)
        c2 = cs * cs - sn2
        d2s = r * cs + r * lam * (c2 * w + lam2 * sn2 * cs * cs) / (w * rw)
        if not third:
            return ds, d2s, None
        s2 = 2.0 * sn * cs
        d3s = -r * sn + r * lam * s2 * (-2.0 / rw + 1.5 * lam2 * c2 / (w * rw)
                                        + 0.375 * lam2 * lam2 * s2 * s2 / (w * w * rw))
        return ds, d2s, d3s

    # ---- right-hand side, readable form (the definition; rhs below must equal it) ----
    def rhs_ref(self, th, y):
        theta, om = self._state(th, y)
        we = om[self.enc]
        tau = -(self.KC @ np.concatenate((theta, om))) - self.tl
        if self.nc:
            phi = theta[self.cm] - self.phase
            ds, d2s, _ = self._kin(phi)
            pref, _ = self._pressure(phi - self.shift)
            pg = self.scale * pref + self.poff
            wi = om[self.cm]
            tau += self.S @ (self.area * ds * pg - self.m_a * ds * d2s * wi * wi)
            jd = self.J0 + self.S @ (self.mbr2 + self.m_a * ds * ds)
        else:
            jd = self.J0
        inv = 1.0 / we
        dy = np.empty(2 * self.n)
        dy[self.qpos] = (om[self.nonenc] - self.rho[self.nonenc] * we) * inv
        dy[self.wsl] = tau / jd * inv
        dy[self.tidx] = inv
        return dy

    # ---- right-hand side, the one the integrator calls --------------------------------
    # The same arithmetic as rhs_ref with fewer NumPy dispatches (each costs ~0.3-1 us
    # on 6-element arrays, which is all the RHS time): the linear parts are one
    # matrix-vector product with precomputed selection/stiffness matrices, constants
    # are stored as length-nc arrays (array*array is cheaper than scalar*array), and
    # the Hermite piece is one gather of precomputed power-basis coefficients.
    def _setup_fast(self):
        n, nc = self.n, self.nc
        N2 = 2 * n
        # E maps y to [theta - rho*theta_e; omega] (2N x 2N).
        E = np.zeros((N2, N2))
        E[self.nonenc, self.qpos] = 1.0
        E[n + np.arange(n), self.wpos] = 1.0
        rho2 = np.concatenate([self.rho, np.zeros(n)])  # d[theta; omega]/d theta_e
        rows = [self.KC @ E]
        rv = [self.KC @ rho2]
        rc = [self.tl.copy()]
        if nc:
            rows += [E[self.cm], E[n + self.cm]]        # theta_cyl - rho*theta_e, omega_cyl
            rv += [self.rho[self.cm]]
            rc += [-self.phase]
        self.fZ = np.vstack(rows)
        self.fRv = np.concatenate(rv)
        self.fRc = np.concatenate(rc)
        self.f_wn = self.wpos[self.nonenc]
        self.f_rhon = self.rho[self.nonenc].copy()
        self.f_iw = int(self.wpos[self.enc])
        if not nc:
            return
        v = lambda x: np.full(nc, float(x))
        self.f_lam2, self.f_r, self.f_rlam = v(self.lam2), v(self.r), v(self.r * self.lam)
        self.f_one, self.f_zero = v(1.0), v(0.0)
        self.f_area, self.f_ma, self.f_mbr2 = v(self.area), v(self.m_a), v(self.mbr2)
        self.f_P = v(self.period)
        # Hermite piece k as a0 + a1 t + a2 t^2 + a3 t^3, t = (x - x0) / h; table rows
        # [x0, 1/h, a0, a1, a2, a3], shifted by one column so that searchsorted(...,
        # 'right') indexes it directly (no "- 1").
        y0, y1, hd0, hd1 = self.hy0, self.hy1, self.hhd0, self.hhd1
        a0 = y0
        a1 = hd0
        a2 = -3 * y0 - 2 * hd0 + 3 * y1 - hd1
        a3 = 2 * y0 + hd0 - 2 * y1 + hd1
        tab = np.vstack([self.hx0, 1.0 / self.hh, a0, a1, a2, a3])
        self.f_tab = np.ascontiguousarray(np.hstack([np.full((6, 1), np.nan), tab]))

    def rhs(self, th, y):
        n, nc = self.n, self.nc
        Z = self.fZ.dot(y)
        V = self.fRv * th
        V += self.fRc
        tau = Z[:n]
        tau += V[:n]
        np.negative(tau, out=tau)                      # -(K theta + C' omega) - T_L
        we = float(y[self.f_iw])
        inv = 1.0 / we
        if nc:
            phi = Z[n:n + nc]
            phi += V[n:]                                   # theta_i - phase
            wi = Z[n + nc:]
            sn, cs = np.sin(phi), np.cos(phi)
            sn2 = sn * sn
            w = self.f_one - self.f_lam2 * sn2
            rw = np.sqrt(w)
            sc = sn * cs
            ds = self.f_r * sn
            ds += self.f_rlam * sc / rw                    # s'
            num = (cs * cs - sn2) * w
            num += self.f_lam2 * sc * sc
            d2s = self.f_r * cs
            d2s += self.f_rlam * num / (w * rw)            # s''
            x = phi - self.shift
            xr = np.fmod(x, self.f_P)
            xr += self.f_P * (xr < self.f_zero)
            R = self.f_tab.take(self.hkey.searchsorted(xr + self.koff, "right"), axis=1)
            t = xr - R[0]
            t *= R[1]
            pref = R[5] * t
            pref += R[4]
            pref *= t
            pref += R[3]
            pref *= t
            pref += R[2]
            pg = self.scale * pref
            pg += self.poff
            ct = self.f_area * pg
            ct -= self.f_ma * d2s * wi * wi
            ct *= ds
            tau += self.S.dot(ct)
            jd = self.f_ma * ds * ds
            jd += self.f_mbr2
            jd = self.S.dot(jd)
            jd += self.J0
            tau /= jd
        else:
            tau /= self.J0
        dy = np.empty(2 * n)
        tau *= inv
        dy[self.wsl] = tau
        q = y.take(self.f_wn)
        q -= self.f_rhon * we
        q *= inv
        dy[self.qpos] = q
        dy[self.tidx] = inv
        return dy

    # ---- analytic Jacobian d f / d y -------------------------------------------------
    def jac(self, th, y):
        n = self.n
        theta, om = self._state(th, y)
        we = om[self.enc]
        tau = -(self.KC @ np.concatenate((theta, om))) - self.tl
        dtau_dth = -self.K.copy()                   # d tau / d theta (N x N)
        dtau_dw = -(self.C + np.diag(self.cabs))    # d tau / d omega
        if self.nc:
            phi = theta[self.cm] - self.phase
            ds, d2s, d3s = self._kin(phi, third=True)
            pref, dpref = self._pressure(phi - self.shift, want_slope=True)
            pg = self.scale * pref + self.poff
            dpg = self.scale * dpref
            wi = om[self.cm]
            w2 = wi * wi
            tau += self.S @ (self.area * ds * pg - self.m_a * ds * d2s * w2)
            jd = self.J0 + self.S @ (self.mbr2 + self.m_a * ds * ds)
            dj = self.S @ (2.0 * self.m_a * ds * d2s)
            diag_th = self.S @ (self.area * (d2s * pg + ds * dpg)
                                - self.m_a * (d2s * d2s + ds * d3s) * w2)
            diag_w = self.S @ (-2.0 * self.m_a * ds * d2s * wi)
            acc = tau / jd
            idx = np.arange(n)
            dtau_dth[idx, idx] += diag_th - acc * dj   # includes -a dJ/dtheta
            dtau_dw[idx, idx] += diag_w
        else:
            jd = self.J0
            acc = tau / jd
        inv = 1.0 / we
        inv2 = inv * inv
        A_th = dtau_dth / jd[:, None]   # d acc / d theta
        A_w = dtau_dw / jd[:, None]     # d acc / d omega
        Jm = np.zeros((2 * n, 2 * n))
        e = self.enc
        wcol = self.wpos
        # q rows: f = omega_i/omega_e - rho_i
        Jm[self.qpos, wcol[self.nonenc]] = inv
        Jm[self.qpos, wcol[e]] = -om[self.nonenc] * inv2
        # omega rows: f = acc/omega_e; theta_j = rho_j theta_e + q_j (encoder: no q)
        Jm[np.ix_(wcol, self.qpos)] = A_th[:, self.nonenc] * inv
        Jm[self.wsl, self.wsl] = A_w * inv
        Jm[wcol, wcol[e]] -= acc * inv2
        # time row
        Jm[self.tidx, wcol[e]] = -inv2
        return Jm


def fd_jac(f, th, y, rel=1e-7):
    J = np.empty((y.size, y.size))
    for i in range(y.size):
        h = rel * max(abs(y[i]), 1e-3)
        yp = y.copy()
        yp[i] += h
        ym = y.copy()
        ym[i] -= h
        J[:, i] = (f(th, yp) - f(th, ym)) / (2 * h)
    return J


class Counted:
    """Wraps the RHS / Jacobian to count every call (solve_ivp's nfev misses the
    calls its finite-difference Jacobian makes for BDF/Radau)."""

    def __init__(self, fn):
        self.fn = fn
        self.calls = 0

    def __call__(self, t, y):
        self.calls += 1
        return self.fn(t, y)


def atol_vector(model):
    a = np.empty(2 * model.n)
    a[model.qpos] = ATOL_ANGLE
    a[model.wpos] = ATOL_SPEED
    a[model.tidx] = ATOL_TIME
    return a


def run_once(model, y0, method, jac_kind, rtol, atol, max_step, t_eval=None):
    f = Counted(model.rhs)
    kw = dict(method=method, rtol=rtol, atol=atol, t_eval=t_eval)
    if max_step is not None:
        kw["max_step"] = max_step
    jc = None
    if method in ("BDF", "Radau", "LSODA") and jac_kind == "analytic":
        jc = Counted(model.jac)
        kw["jac"] = jc
    c0 = time.process_time()
    t0 = time.perf_counter()
    sol = solve_ivp(f, (0.0, CYCLE), y0, **kw)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    return sol, (wall, cpu), f.calls, (jc.calls if jc else 0)


def check(model, y0, ref_th, ref_w, method, jk, rtol, atol, max_step, tol_rpm):
    """One run on the reference grid: accuracy against the C++ trace."""
    sol, wall, ncall, njac = run_once(model, y0, method, jk, rtol, atol, max_step, ref_th)
    ienc = model.wpos[model.enc]
    c = dict(method=method, jac=jk, rtol=rtol, max_step=max_step, ok=False, dmax=None,
             first_wall=wall[0])
    if sol.success and sol.y.shape[1] == ref_th.size:
        c["dmax"] = float(np.max(np.abs(sol.y[ienc] - ref_w))) * RPM
        c["ok"] = c["dmax"] <= tol_rpm
    else:
        c["message"] = sol.message
    return c


def time_best(model, y0, c, atol_base, rtol0, repeats):
    """Best-of-repeats wall time of one cycle without an output grid (BM_Cycle writes
    none either; solve_ivp's steps do not depend on t_eval, so the accuracy check of
    the same configuration applies)."""
    atol = atol_base * (c["rtol"] / rtol0)
    best = best_cpu = math.inf
    for _ in range(repeats):
        sol, (wall, cpu), ncall, njac = run_once(model, y0, c["method"], c["jac"], c["rtol"],
                                                 atol, c["max_step"])
        best = min(best, wall)
        best_cpu = min(best_cpu, cpu)
    c.update(best=best, best_cpu=best_cpu, nfev=int(sol.nfev), njev=int(sol.njev), nlu=int(sol.nlu),
             rhs_calls=ncall, jac_calls=njac, steps=int(sol.t.size - 1))
    return sol


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("export", help="JSON written by flywheel simulate --export-model")
    ap.add_argument("--repeats", type=int, default=5, help="timing repeats (best of)")
    ap.add_argument("--methods", default="LSODA,BDF,Radau,DOP853,RK45")
    ap.add_argument("--tol-rpm", type=float, default=0.01, help="matched-accuracy bound [rpm]")
    ap.add_argument("--no-scan", action="store_true",
                    help="skip the loosened-tolerance scan (fastest SciPy run within --tol-rpm)")
    ap.add_argument("--quiet", action="store_true", help="only the JSON line")
    args = ap.parse_args()

    with open(args.export) as fh:
        j = json.load(fh)
    model = Model(j)
    y0 = np.asarray(j["y0"], float)
    ref_th = np.asarray(j["reference_theta"], float)
    ref_w = np.asarray(j["reference_encoder_speed"], float)
    rtol0 = float(j["rtol"])
    atol0 = atol_vector(model)
    say = (lambda *a: None) if args.quiet else (lambda *a: print(*a, file=sys.stderr))

    # Self-checks: the fast RHS against the readable one, and the analytic Jacobian
    # against central differences, at y0 over the cycle.
    ths = np.linspace(0.0, CYCLE, 97)
    fa = np.array([model.rhs(th, y0) for th in ths])
    fb = np.array([model.rhs_ref(th, y0) for th in ths])
    # per component, relative to that component's largest magnitude over the cycle.
    # They differ by rounding only, but not by 1e-16: rhs_ref (like engine_impl.h)
    # forms element deflections from absolute angles theta = rho theta_e + q (~10 rad,
    # cancelling to ~1e-3 rad), rhs from q directly, which keeps ~4 more digits; on
    # stiff, light masses that shows as ~1e-9 relative. A real slip would be O(1).
    rng = np.abs(fb).max(axis=0)
    rng[rng == 0.0] = 1.0
    rhs_err = float(np.max(np.abs(fa - fb) / rng))
    say(f"fast RHS vs readable RHS: max diff {rhs_err:.2e} (relative to each component's range)")
    if not rhs_err <= 1e-6:
        raise SystemExit(f"peer_scipy: fast RHS disagrees with rhs_ref ({rhs_err:.2e})")
    jac_err = 0.0
    for th in np.linspace(0.05, CYCLE - 0.05, 7):
        Ja = model.jac(th, y0)
        Jf = fd_jac(model.rhs, th, y0)
        scale = np.abs(Jf).max(axis=1, keepdims=True)   # per row (per equation)
        scale[scale == 0.0] = 1.0
        jac_err = max(jac_err, float(np.max(np.abs(Ja - Jf) / scale)))
    say(f"analytic Jacobian vs central differences: max err {jac_err:.2e} (relative to each row's largest entry)")

    # RHS cost (the state of BM_Rhs: y0, theta_e from 0.1 in steps of 1e-3).
    def per_call_us(fn, n):   # best of 3, CPU time (process_time) per call
        best = math.inf
        for _ in range(3):
            th = 0.1
            t0 = time.process_time()
            for _ in range(n):
                fn(th, y0)
                th += 1e-3
            best = min(best, (time.process_time() - t0) / n * 1e6)
        return best
    rhs_us = per_call_us(model.rhs, 20000)
    rhs_ref_us = per_call_us(model.rhs_ref, 5000)
    jac_us = per_call_us(model.jac, 2000)
    say(f"RHS (CPU) {rhs_us:.2f} us/call (readable form {rhs_ref_us:.2f}), analytic Jacobian {jac_us:.2f} us/call")

    # 1. Same settings as the C++ side: exported rtol, SolverOptions atol, 1 deg max step.
    say(f"-- same settings as CVODES: rtol {rtol0:g}, atol angle/speed/time "
        f"{ATOL_ANGLE:g}/{ATOL_SPEED:g}/{ATOL_TIME:g}, max step 1 deg")
    same = []
    for method in args.methods.split(","):
        jkinds = ["analytic", "fd"] if method in ("BDF", "Radau", "LSODA") else ["none"]
        for jk in jkinds:
            c = check(model, y0, ref_th, ref_w, method, jk, rtol0, atol0, MAX_STEP, args.tol_rpm)
            if c["ok"]:
                time_best(model, y0, c, atol0, rtol0, args.repeats)
            same.append(c)
            say(fmt(c))
    # 2. Loosened: the fastest SciPy run whose speed still agrees to --tol-rpm (rtol and
    #    atol scaled together by 10x steps, with and without the 1 deg step cap).
    loose = []
    if not args.no_scan:
        say(f"-- loosened tolerances, fastest run within {args.tol_rpm} rpm")
        for method in args.methods.split(","):
            jk = "analytic" if method in ("BDF", "Radau") else ("fd" if method == "LSODA" else "none")
            for ms in (MAX_STEP, None):
                for e in range(1, 5):
                    rt = rtol0 * 10.0 ** e
                    c = check(model, y0, ref_th, ref_w, method, jk, rt, atol0 * 10.0 ** e, ms,
                              args.tol_rpm)
                    if not c["ok"]:
                        say(fmt(c))
                        break
                    time_best(model, y0, c, atol0, rtol0, max(2, args.repeats // 2))
                    loose.append(c)
                    say(fmt(c))
    passing = [c for c in same if c["ok"]]
    if not passing:
        print(json.dumps({"peer": "scipy", "error": "no method matched the C++ trace",
                          "candidates": same}))
        return 1
    # Selection by CPU time (process_time): on a shared machine wall time mostly
    # measures the neighbours; both are reported.
    win = min(passing, key=lambda c: c["best_cpu"])
    sol = time_best(model, y0, win, atol0, rtol0, args.repeats)   # re-time the winner
    y_end = sol.y[:, -1]
    per = float(np.max(np.abs(y_end[model.wsl] - y0[model.wsl])))   # C++ converged to 1e-4 rad/s
    out = {
        "peer": "scipy",
        "scipy": __import__("scipy").__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "method": win["method"],
        "jacobian": win["jac"],
        "rtol": rtol0,
        "atol": {"angle": ATOL_ANGLE, "speed": ATOL_SPEED, "time": ATOL_TIME},
        "max_step_rad": MAX_STEP,
        "selected_by": "min CPU time per cycle",
        "time_per_cycle_s": win["best"],
        "cpu_per_cycle_s": win["best_cpu"],
        "repeats": args.repeats,
        "nfev": win["nfev"],
        "njev": win["njev"],
        "nlu": win["nlu"],
        "rhs_calls": win["rhs_calls"],
        "jac_calls": win["jac_calls"],
        "steps": win["steps"],
        "max_abs_dspeed_rpm": win["dmax"],
        "tol_rpm": args.tol_rpm,
        "cycle_time_s": float(y_end[model.tidx]),
        "periodicity_speed_rpm": per * RPM,
        "rhs_us": rhs_us,
        "rhs_ref_us": rhs_ref_us,
        "jac_us": jac_us,
        "jac_check_max_rel_err": jac_err,
        "rhs_vs_ref_max_rel_diff": rhs_err,
        "same_settings": [slim(c) for c in same],
    }
    lp = [c for c in loose if c["ok"]]
    if lp:
        fw = min(lp, key=lambda c: c["best_cpu"])
        out["fastest_passing"] = slim(fw)
        out["loosened"] = [slim(c) for c in loose]
    print(json.dumps(out))
    return 0


def slim(c):
    return {k: (float(f"{v:.6g}") if isinstance(v, float) else v) for k, v in c.items()}


def fmt(c):
    ms = "1deg" if c["max_step"] else "free"
    head = f"{c['method']:6s} jac={c['jac']:8s} rtol {c['rtol']:.0e} step {ms}: "
    if c["dmax"] is None:
        return head + "failed: " + c.get("message", "")
    s = head + f"max|dspeed| {c['dmax']:.2e} rpm {'ok  ' if c['ok'] else 'FAIL'}"
    if "best" in c:
        s += (f"; best {c['best']*1e3:7.1f} ms (cpu {c['best_cpu']*1e3:6.1f}), nfev {c['nfev']}, njev {c['njev']}, "
              f"rhs calls {c['rhs_calls']}, steps {c['steps']}")
    return s


if __name__ == "__main__":
    sys.exit(main())
