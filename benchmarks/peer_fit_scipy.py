#!/usr/bin/python3
"""SciPy peer of flywheel's reduced calibration fit (benchmarks only).

The fit: 3 parameters of configs/d12_simple.json against the S6 flywheel speed of two
test-bed points (datasets/d12_testbed/points/1500rpm_100pct.json, 1900rpm_100pct.json).

Model. Per point, `flywheel simulate ENGINE --op OP --export-model F --json` resolves the
model (OP written to a temp dir: the point's speed_rpm and load_torque, its pressure from
the point itself, `pressure.dataset`, crankcase 1 bar). The equations and the fast RHS
are benchmarks/peer_scipy.py's Model (imported, not copied). io/output.cc ExportModel
writes c_abs = friction_scale * absolute_damping (the scale the C++ solved at nominal
parameters); FitModel divides that scale (from the --json result) back out, so the fit
scales the config's dampings by its own unknown s, as Torques() in model/engine_impl.h
does (tau_i = -s c_i omega_i).

Free parameters (registry names and parametrisation of `flywheel print-config`):
  x0 = ln J   mass.flywheel.inertia          (log)
  x1 = ln k   element.shaft_6_fw.stiffness   (log)
  x2 = d/0.0175  pressure.shift, d [rad]     (linear, scale 0.0175): p_g uses p_ref(phi - d)
Start: J and k at 0.9 x nominal, shift 0.

Per point and parameter vector: the periodic steady state with the friction balance,
as model/simulator.cc SolvePeriodic: unknowns z (the 2N-1 section states at theta_e = 0
mod 4 pi) and s; residual [Phi(z) - z, 4 pi / T_cycle - w_meas]; chord iteration with
the monodromy of the mean-inertia linear model (one expm, augmented by s and the
mean-speed row, scaled by the tolerances, minimum-norm least squares); converged when
the speed residuals (and mean speed) <= --pss-tol-speed [rad/s], the angle residuals <=
--pss-tol-angle [rad], and the chord step within 10x those. Start: the linear model's
harmonic response along rigid rotation (first evaluation of a point), afterwards the
converged (z, s) of the nearest parameter vector evaluated so far (warm start).
w_meas = 4 pi / sum_j(dtheta_j / w_j) over the S6 samples (time mean of the record).

Simulated measurement: the passage times t(a) of the marks a = theta_j -+ interval/2
(mod 720 deg; t(a + 4 pi) = t(a) + T_cycle) read from the converged cycle (time is a
state; solve_ivp dense output at the mark angles); sim_j = interval / (t_hi - t_lo).
Residual r_j = (meas_j - sim_j)/sigma_j [rpm], AR(1)-whitened in angle order with the
signal's lag1_correlation rho: w_1 = r_1, w_k = (r_k - rho r_{k-1})/sqrt(1 - rho^2).
Cost = 1/2 sum w^2 over both points (the Ceres convention, = least_squares' cost).

Solver: scipy.optimize.least_squares, 'trf', its FD Jacobian (--jac, default '2-point'),
x_scale 1 (each x is O(1) in its registry scale), ftol = xtol = gtol = 1e-10. FD step
--fd-step in every x (scipy's is diff_step*|x|, so the shift enters as x2 + 1, a mere
translation). Default 1e-2: at the PSS tolerance the cost is noisy (~1e-2: the last
cycle depends on the warm start); with --pss-tol-speed 1e-7 --pss-tol-angle 1e-10 the
fit converges in gradient and 1e-3 works (the integrator's own noise is smaller).
--validate first compares the peer at nominal parameters with the C++ periodic solution
(same mean speed as the C++: the op's speed_rpm): instantaneous flywheel speed against
the exported reference trace, interval means against those from the C++ time_s trace.
Last stdout line: one JSON object; log on stderr. Run with Debian's /usr/bin/python3.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.linalg import expm
from scipy.integrate import solve_ivp
from scipy.optimize import least_squares

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import peer_scipy as peer  # noqa: E402

RPM, CYCLE, DEG = 30.0 / math.pi, 4.0 * math.pi, math.pi / 180.0
SHIFT_SCALE = 0.0175
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
say = lambda *a: print(*a, file=sys.stderr, flush=True)  # noqa: E731


class FitModel(peer.Model):
    """peer.Model with J_fw, k_e, pressure shift and friction scale settable in place."""

    def __init__(self, j, friction_scale, fw, elem):
        super().__init__(j)
        self.fw, self.elem = fw, elem
        self.cabs_base = self.cabs / friction_scale
        self.J_nom = float(self.J0[fw])
        self.k_nom = float(j["elements"][elem]["k"])
        el = j["elements"][elem]
        g = float(el["ratio"])
        a, b = (1.0 / g, 1.0) if el.get("frame_to", False) else (1.0, g)
        self.be = np.zeros(self.n)
        self.be[el["from"]] += a
        self.be[el["to"]] -= b
        self.K_base, self.C_rel, self.shift_base = self.K.copy(), self.C.copy(), self.shift.copy()
        ds, _, _ = self._kin(2.0 * math.pi * np.arange(360) / 360.0)   # MeanInertias
        self.J_cyl = self.S @ np.full(self.nc, self.mbr2 + self.m_a * np.mean(ds * ds))

    def set(self, J, k, shift, s):
        self.J0 = self.J0.copy()
        self.J0[self.fw] = J
        self.K = self.K_base + (k - self.k_nom) * np.outer(self.be, self.be)
        self.cabs = s * self.cabs_base
        self.KC = np.hstack([self.K, self.C_rel + np.diag(self.cabs)])
        self.shift = self.shift_base + shift
        self._setup_fast()

    def rigid_torques(self, th, w):
        """Torques on every mass along rigid rotation (rows: encoder angles th)."""
        theta = self.rho[None, :] * th[:, None]
        om = self.rho * w
        tau = -(theta @ self.K.T) - (self.C_rel + np.diag(self.cabs)) @ om - self.tl
        phi = theta[:, self.cm] - self.phase
        ds, d2s, _ = self._kin(phi)
        pg = self.scale * self._pressure(phi - self.shift)[0] + self.poff
        return tau + (self.area * ds * pg - self.m_a * ds * d2s * om[self.cm] ** 2) @ self.S.T


class Point:
    """One operating point: its S6 data, exported model and PSS warm-start cache."""

    def __init__(self, path, engine, args, tmp, cfg):
        d = json.load(open(path))
        s6 = [s for s in d["speed"] if s["instrument"] == "s6"]
        assert len(s6) == 1, f"{path}: one s6 speed signal expected"
        s6 = s6[0]
        self.name = d["name"]
        o = np.argsort(np.asarray(s6["theta_deg"], float))
        self.th_deg = np.asarray(s6["theta_deg"], float)[o]
        self.meas = np.asarray(s6["speed_rpm"], float)[o]
        self.sigma = np.asarray(s6["sigma_rpm"], float)[o]
        self.rho_ar = float(s6["lag1_correlation"])
        self.iv = float(s6["interval_deg"]) * DEG
        self.w_meas = CYCLE / np.sum(self.iv / (self.meas / RPM))
        op = {"name": self.name, "speed_rpm": d["speed_rpm"], "load_torque": d["load_torque"],
              "balance": "friction",
              "pressure": {"dataset": os.path.abspath(path), "crankcase_pressure_bar": 1.0}}
        opf, exf = os.path.join(tmp, self.name + "_op.json"), os.path.join(tmp, self.name + "_model.json")
        json.dump(op, open(opf, "w"))
        out = subprocess.run([args.flywheel, "simulate", engine, "--op", opf, "--export-model", exf,
                              "--json"], check=True, capture_output=True, text=True).stdout
        self.cpp = json.loads(out)
        self.j = json.load(open(exf))
        masses = [m["name"] for m in self.j["masses"]]
        fw = masses.index("flywheel")
        els = [e["name"] for e in cfg["elements"]]
        ie = els.index("shaft_6_fw")
        ex = self.j["elements"][ie]   # the export keeps the config's element order: check
        assert (masses[ex["from"]], masses[ex["to"]]) == ("throw6", "flywheel"), ex
        assert s6["body"] == masses[self.j["encoder_mass"]], "S6 must be on the encoder body"
        self.s_cpp = float(self.cpp["operating_point"]["friction_scale"])
        self.w_op = float(d["speed_rpm"]) / RPM
        self.m = FitModel(self.j, self.s_cpp, fw, ie)
        self.cabs_cfg = {m["name"]: m.get("absolute_damping", 0.0) for m in cfg["masses"]}
        for i, nm in enumerate(masses):   # c_abs / friction_scale is the config's value
            assert abs(self.m.cabs_base[i] - self.cabs_cfg[nm]) <= 1e-12 + 1e-9 * self.cabs_cfg[nm]
        # mark angles (deg, mod 720) and where each sample's two marks are in that list
        lo, hi = self.th_deg - self.iv / DEG / 2, self.th_deg + self.iv / DEG / 2
        marks = np.unique(np.round(np.mod(np.concatenate([lo, hi]), 720.0), 9))
        self.t_eval = np.append(marks, 720.0) * DEG if marks[-1] < 720.0 else marks * DEG
        pos = lambda a: np.searchsorted(self.t_eval, np.round(np.mod(a, 720.0), 9) * DEG - 1e-12)
        self.ilo, self.ihi = pos(lo), pos(hi)
        self.klo, self.khi = np.floor(np.round(lo, 9) / 720.0), np.floor(np.round(hi, 9) / 720.0)
        self.atol = np.empty(2 * self.m.n)
        self.atol[self.m.qpos], self.atol[self.m.wpos] = self.j["atol_angle"], self.j["atol_speed"]
        self.atol[self.m.tidx] = self.j["atol_time"]
        self.rtol = args.rtol if args.rtol else float(self.j["rtol"])
        ms = self.j["max_step"] if args.max_step_deg is None else args.max_step_deg * DEG
        self.max_step = ms if ms > 0 else np.inf
        self.cache = []   # (x, z, s) of converged evaluations

    # ---- periodic steady state ------------------------------------------------------
    def chord(self, s, w, tol):
        """Scaled chord matrix of the mean-inertia linear model (SolvePeriodic)."""
        m, n = self.m, self.m.n
        nz, T = 2 * n - 1, CYCLE / w
        Jb = m.J0 + m.J_cyl
        Cabs = np.diag(m.cabs_base)
        C = m.C_rel + s * Cabs
        Ac = np.zeros((2 * n + 1, 2 * n + 1))
        Ac[:n, n:2 * n] = np.eye(n)
        Ac[n:2 * n, :n] = -m.K / Jb[:, None]
        Ac[n:2 * n, n:2 * n] = -C / Jb[:, None]
        Ac[n:2 * n, 2 * n] = -np.diag(Cabs) * m.rho * w / Jb
        Phi = expm(Ac * T)
        E = np.zeros((2 * n + 1, nz + 1))
        Pr = np.zeros((nz + 1, 2 * n + 1))
        E[m.nonenc, m.qpos] = 1.0
        E[n + np.arange(n), m.wpos] = 1.0
        E[2 * n, nz] = 1.0
        Pr[m.qpos, m.nonenc] = 1.0
        Pr[m.qpos, m.enc] = -m.rho[m.nonenc]
        Pr[m.wpos, n + np.arange(n)] = 1.0
        Pr[nz, m.enc] = 1.0 / T
        A = Pr @ Phi @ E
        A[:nz, :nz] -= np.eye(nz)
        sx = np.empty(nz + 1)
        sx[m.qpos], sx[m.wpos] = tol[1], tol[0]
        sx[nz] = tol[0] / abs(A[nz, nz])
        return np.linalg.pinv(A * sx[None, :] / sx[:, None], rcond=1e-10), sx

    def harmonic_start(self, w):
        """Linear harmonic response to the rigid-rotation torques, section state at 0."""
        m, n, M = self.m, self.m.n, 1440
        tau = m.rigid_torques(CYCLE * np.arange(M) / M, w)
        Jb = m.J0 + m.J_cyl
        C = m.C_rel + np.diag(m.cabs)
        x0 = np.linalg.lstsq(m.K, tau.mean(axis=0), rcond=1e-10)[0]
        F = 2.0 * np.fft.fft(tau, axis=0)[1:97] / M
        v0 = np.zeros(n)
        for k in range(1, 97):
            nu = 0.5 * k * w
            X = np.linalg.solve(m.K - nu * nu * np.diag(Jb) + 1j * nu * C, F[k - 1])
            x0 += X.real
            v0 += (1j * nu * X).real
        z = np.empty(2 * n - 1)
        z[m.qpos] = x0[m.nonenc] - m.rho[m.nonenc] * x0[m.enc]
        z[m.wpos] = m.rho * w + v0
        return z

    def cycle(self, z, t_eval):
        y0 = np.append(z, 0.0)
        sol = solve_ivp(self.m.rhs, (0.0, CYCLE), y0, method=self.method, rtol=self.rtol,
                        atol=self.atol, max_step=self.max_step, t_eval=t_eval)
        if not sol.success:
            raise RuntimeError(f"{self.name}: solve_ivp failed: {sol.message}")
        return sol

    def pss(self, x, w, tol, t_eval, max_it=25):
        """Periodic steady state at parameters x with mean speed w; returns the last
        cycle's solution, s, cycles integrated and the residual history."""
        J, k, sh = math.exp(x[0]), math.exp(x[1]), SHIFT_SCALE * x[2]
        m, nz = self.m, 2 * self.m.n - 1
        if self.cache:
            _, z, s = min(self.cache, key=lambda c: float(np.sum((c[0] - x) ** 2)))
            z = z.copy()
        else:   # rigid energy balance, then the harmonic start
            m.set(J, k, sh, 0.0)
            th = CYCLE * (np.arange(2880) + 0.5) / 2880
            gas = m.rho @ (m.rigid_torques(th, w).mean(axis=0) + m.tl)
            s = (gas - m.rho[m.load] * m.tl[m.load]) / (np.sum(m.cabs_base * m.rho ** 2) * w)
            m.set(J, k, sh, s)
            z = self.harmonic_start(w)
        m.set(J, k, sh, s)
        Ainv, sx = self.chord(s, w, tol)
        hist = []
        for it in range(max_it):
            m.set(J, k, sh, s)
            sol = self.cycle(z, t_eval)
            ye = sol.y[:, -1]
            res = np.append(ye[:nz] - z, CYCLE / ye[m.tidx] - w)
            rs = max(np.max(np.abs(res[m.wpos])), abs(res[nz]))
            ra = np.max(np.abs(res[m.qpos]))
            du = sx * (Ainv @ (res / sx))
            hist.append(rs)
            if (rs <= tol[0] and ra <= tol[1] and np.max(np.abs(du[m.wpos])) <= 10 * tol[0]
                    and np.max(np.abs(du[m.qpos])) <= 10 * tol[1]):
                return sol, s, z, it + 1, hist
            z = z - du[:nz]
            s = s - du[nz]
            if not s > 0:
                raise RuntimeError(f"{self.name}: friction scale driven to {s}")
        raise RuntimeError(f"{self.name}: PSS not converged in {max_it} cycles: {hist}")

    def simulated(self, t):
        """Interval-mean speeds [rpm] of the S6 samples from the mark times t(t_eval)."""
        T = t[-1]
        tlo = t[self.ilo] + self.klo * T
        thi = t[self.ihi] + self.khi * T
        return self.iv / (thi - tlo) * RPM

    def residual(self, x, tol):
        sol, s, z, ncyc, hist = self.pss(x, self.w_meas, tol, self.t_eval)
        self.cache.append((np.array(x, float), z, s))
        r = (self.meas - self.simulated(sol.y[self.m.tidx])) / self.sigma
        w = np.empty_like(r)
        w[0] = r[0]
        w[1:] = (r[1:] - self.rho_ar * r[:-1]) / math.sqrt(1.0 - self.rho_ar ** 2)
        return w, s, ncyc


def validate(p, x_nom, tol):
    """Peer at nominal parameters and the C++'s mean speed against the C++ solution."""
    ref_th = np.asarray(p.j["reference_theta"], float)
    grid = np.unique(np.concatenate([ref_th, p.t_eval]))
    cache, p.cache = p.cache, []
    sol, s, z, ncyc, hist = p.pss(x_nom, p.w_op, tol, grid)
    p.cache = cache
    w_peer = np.interp(ref_th, sol.t, sol.y[p.m.wpos[p.m.enc]])
    d_inst = np.max(np.abs(w_peer - np.asarray(p.j["reference_encoder_speed"]))) * RPM
    # C++ interval means from its periodic trace's time_s (1 deg grid) and cycle time
    tr = p.cpp["trace"]
    tc = np.append(np.asarray(tr["time_s"], float), p.cpp["cycle_time_s"])
    thc = np.append(np.asarray(tr["theta_deg"], float), 720.0)
    tm = np.interp(p.t_eval / DEG, thc, tc)
    assert np.all(np.isin(np.round(p.t_eval / DEG, 6), np.round(thc, 6))), "marks not on C++ grid"
    T = p.cpp["cycle_time_s"]
    cpp_iv = p.iv / (tm[p.ihi] + p.khi * T - tm[p.ilo] - p.klo * T) * RPM
    peer_iv = p.simulated(sol.y[p.m.tidx, np.searchsorted(sol.t, p.t_eval)])
    return {"point": p.name, "cycles": ncyc, "residual_history_rpm": [h * RPM for h in hist],
            "friction_scale_peer": s, "friction_scale_cpp": p.s_cpp,
            "max_abs_d_speed_inst_rpm": d_inst,
            "max_abs_d_interval_mean_rpm": float(np.max(np.abs(peer_iv - cpp_iv))),
            "cycle_time_peer_s": float(sol.y[p.m.tidx, -1]), "cycle_time_cpp_s": T}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flywheel", default=os.path.join(ROOT, "build", "flywheel"))
    ap.add_argument("--engine", default=os.path.join(ROOT, "configs", "d12_simple.json"))
    ap.add_argument("--points", nargs=2, default=[
        os.path.join(ROOT, "datasets/d12_testbed/points/1500rpm_100pct.json"),
        os.path.join(ROOT, "datasets/d12_testbed/points/1900rpm_100pct.json")])
    ap.add_argument("--rtol", type=float, default=None, help="default: the exported rtol")
    ap.add_argument("--max-step-deg", type=float, default=None,
                    help="solve_ivp max_step [deg] (default: the exported max_step; 0 = none)")
    ap.add_argument("--method", default="RK45", help="solve_ivp method")
    ap.add_argument("--pss-tol-speed", type=float, default=1e-4, help="[rad/s]")
    ap.add_argument("--pss-tol-angle", type=float, default=1e-7, help="[rad]")
    ap.add_argument("--jac", default="2-point", choices=["2-point", "3-point"])
    ap.add_argument("--fd-step", type=float, default=1e-2, help="FD step, the same in every x")
    ap.add_argument("--ftol", type=float, default=1e-10)
    ap.add_argument("--xtol", type=float, default=1e-10)
    ap.add_argument("--gtol", type=float, default=1e-10)
    ap.add_argument("--max-nfev", type=int, default=100)
    ap.add_argument("--validate", action="store_true", help="check against the C++ first")
    ap.add_argument("--no-fit", action="store_true", help="only --validate")
    args = ap.parse_args()
    tol = (args.pss_tol_speed, args.pss_tol_angle)
    cfg = json.load(open(args.engine))
    t_setup = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:   # the C++ exports (not in the fit's time)
        pts = [Point(f, args.engine, args, tmp, cfg) for f in args.points]
    t_setup = time.perf_counter() - t_setup
    for p in pts:
        p.method = args.method
        say(f"{p.name}: {p.meas.size} S6 samples, w_meas {p.w_meas * RPM:.4f} rpm (op {p.w_op * RPM:g}), "
            f"rho {p.rho_ar:.4f}, C++ friction scale {p.s_cpp:.6g}")
    m0 = pts[0].m
    x_nom = np.array([math.log(m0.J_nom), math.log(m0.k_nom), 0.0])
    out = {"peer": "scipy-fit", "scipy": __import__("scipy").__version__, "numpy": np.__version__,
           "method": args.method, "rtol": pts[0].rtol, "max_step_deg": pts[0].max_step / DEG,
           "pss_tol_speed": tol[0], "pss_tol_angle": tol[1], "setup_wall_s": t_setup}
    if args.validate:
        out["validation"] = []
        for p in pts:
            v = validate(p, x_nom, tol)
            say(f"validate {p.name}: inst speed max|d| {v['max_abs_d_speed_inst_rpm']:.2e} rpm, "
                f"interval means max|d| {v['max_abs_d_interval_mean_rpm']:.2e} rpm, friction scale "
                f"{v['friction_scale_peer']:.8g} vs C++ {v['friction_scale_cpp']:.8g}, {v['cycles']} cycles")
            out["validation"].append(v)
    if args.no_fit:
        print(json.dumps(out))
        return 0
    x0 = np.array([math.log(0.9 * m0.J_nom), math.log(0.9 * m0.k_nom), 0.0])
    stats = {"fun_calls": 0, "cycles": 0}

    def fun(x):
        stats["fun_calls"] += 1
        ws, info = [], []
        for p in pts:
            try:
                w, s, nc = p.residual(x, tol)
            except RuntimeError as e:   # trf shrinks its trust region on non-finite f
                say(f"  eval {stats['fun_calls']} x {x}: {e}")
                return np.full(sum(q.meas.size for q in pts), np.inf)
            stats["cycles"] += nc
            ws.append(w)
            info.append(f"{p.name} s {s:.6f} ({nc} cyc)")
        f = np.concatenate(ws)
        say(f"  eval {stats['fun_calls']:3d} x [{x[0]:.8f} {x[1]:.8f} {x[2]:.8f}] cost "
            f"{0.5 * f @ f:.8g}; " + ", ".join(info))
        return f

    # scipy's FD step is diff_step * |x|: tiny for the shift at its null 0. So the shift
    # enters least_squares as x2 + 1 (a translation: same steps, same problem), and
    # diff_step = fd_step / |xi0| makes the step about fd_step in every x.
    off = np.array([0.0, 0.0, 1.0])
    diff_step = args.fd_step / np.abs(x0 + off)
    c0, t0 = time.process_time(), time.perf_counter()
    res = least_squares(lambda xi: fun(xi - off), x0 + off, jac=args.jac, method="trf",
                        x_scale=1.0, diff_step=diff_step, ftol=args.ftol, xtol=args.xtol,
                        gtol=args.gtol, max_nfev=args.max_nfev)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    x = res.x - off
    out.update({
        "jac": args.jac, "fd_step": args.fd_step, "ftol": args.ftol, "xtol": args.xtol,
        "gtol": args.gtol, "x_scale": 1.0, "x0": x0.tolist(), "x": x.tolist(),
        "params": {"mass.flywheel.inertia": math.exp(x[0]),
                   "element.shaft_6_fw.stiffness": math.exp(x[1]),
                   "pressure.shift": SHIFT_SCALE * x[2]},
        "nominal": {"mass.flywheel.inertia": m0.J_nom, "element.shaft_6_fw.stiffness": m0.k_nom},
        "cost": float(res.cost), "nfev": int(res.nfev), "njev": int(res.njev),
        "residual_evaluations": stats["fun_calls"], "pss_cycles": stats["cycles"],
        "status": int(res.status), "message": res.message, "optimality": float(res.optimality),
        "wall_s": wall, "cpu_s": cpu,
        "friction_scale": [min(p.cache, key=lambda c: float(np.sum((c[0] - x) ** 2)))[2] for p in pts],
        "n_residuals": int(res.fun.size), "points": [p.name for p in pts],
        "w_meas_rpm": [p.w_meas * RPM for p in pts]})
    say(f"done: {res.message} cost {res.cost:.8g}, nfev {res.nfev}, njev {res.njev}, "
        f"{stats['cycles']} cycles, wall {wall:.1f} s, cpu {cpu:.1f} s")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
