"""The same channel OCP solved to convergence by IPOPT (CasADi): the reference solution.

Multiple shooting on exactly the expressions of :mod:`iap.control.gmpc.problem`, with
the soft constraints' slacks as explicit variables carrying the same L1 + L2
penalties the acados solver uses. Used to check the real-time solver (closed-loop
cost, benchmarks, tests); not fast, not meant to fly.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from iap.control.gmpc.problem import ChannelOcp


class IpoptChannelSolver:
    def __init__(self, ch: ChannelOcp, horizon: int, tol: float = 1e-10):
        self.ch, self.N = ch, horizon
        nx, nu, npar = ch.x.shape[0], ch.u.shape[0], ch.p.shape[0]
        N = horizon
        X = ca.MX.sym("X", nx, N + 1)
        U = ca.MX.sym("U", nu, N)
        P = ca.MX.sym("P", npar, N + 1)
        x0 = ca.MX.sym("x0", nx)
        ny, ny_e = ch.y.shape[0], ch.y_e.shape[0]
        W = ca.MX.sym("W", ny, ny)
        W_e = ca.MX.sym("W_e", ny_e, ny_e)
        lbx_s = ca.MX.sym("lbx_soft", max(len(ch.bx_idx), 1))
        nh, nh_e = ch.h.shape[0], ch.h_e.shape[0]
        uh = ca.MX.sym("uh", nh)
        uh_e = ca.MX.sym("uh_e", nh_e)
        lbu = ca.MX.sym("lbu", nu)
        ubu = ca.MX.sym("ubu", nu)
        # slack weights: path (L1, L2) per soft constraint, terminal likewise
        ns = len(ch.h_soft) + len(ch.bx_idx)
        ns_e = len(ch.h_e_soft) + len(ch.bx_idx)
        z = ca.MX.sym("z", max(ns, 1))
        Z = ca.MX.sym("Z", max(ns, 1))
        z_e = ca.MX.sym("z_e", max(ns_e, 1))
        Z_e = ca.MX.sym("Z_e", max(ns_e, 1))
        S = ca.MX.sym("S", max(ns, 1), N + 1) if ns else None
        S_e = ca.MX.sym("S_e", ns_e) if ns_e else None
        f, yf, hf = ch.fn("x_next"), ch.fn("y"), ch.fn("h")
        yef, hef = ch.fn("y_e"), ch.fn("h_e")
        J = 0
        g, lbg, ubg = [X[:, 0] - x0], [np.zeros(nx)], [np.zeros(nx)]
        hard = [i for i in range(nh) if i not in ch.h_soft]
        for i in range(N):
            xi, ui, pi = X[:, i], U[:, i], P[:, i]
            y = yf(xi, ui, pi)
            J += 0.5 * ca.mtimes([y.T, W, y])
            g.append(X[:, i + 1] - f(xi, ui, pi))
            lbg.append(np.zeros(nx))
            ubg.append(np.zeros(nx))
            h = hf(xi, ui, pi)
            for k in hard:
                g.append(h[k] - uh[k])
                lbg.append([-np.inf])
                ubg.append([0.0])
            soft = [h[k] - uh[k] for k in ch.h_soft]
            if i > 0:
                soft += [lbx_s[j] - xi[idx] for j, idx in enumerate(ch.bx_idx)]
            for j, expr in enumerate(soft):
                s_ij = S[j, i]
                g.append(expr - s_ij)
                lbg.append([-np.inf])
                ubg.append([0.0])
                J += z[j] * s_ij + 0.5 * Z[j] * s_ij**2
            g.append(ui - ubu)
            lbg.append(-np.inf * np.ones(nu))
            ubg.append(np.zeros(nu))
            g.append(lbu - ui)
            lbg.append(-np.inf * np.ones(nu))
            ubg.append(np.zeros(nu))
        xN, pN = X[:, N], P[:, N]
        y_e = yef(xN, pN)
        J += 0.5 * ca.mtimes([y_e.T, W_e, y_e])
        h_e = hef(xN, pN)
        soft_e = [lbx_s[j] - xN[idx] for j, idx in enumerate(ch.bx_idx)]
        soft_e += [h_e[k] - uh_e[k] for k in ch.h_e_soft]
        for j, expr in enumerate(soft_e):
            g.append(expr - S_e[j])
            lbg.append([-np.inf])
            ubg.append([0.0])
            J += z_e[j] * S_e[j] + 0.5 * Z_e[j] * S_e[j] ** 2
        dec = [ca.vec(X), ca.vec(U)]
        if ns:
            dec.append(ca.vec(S))
        if ns_e:
            dec.append(S_e)
        w = ca.vertcat(*dec)
        params = ca.vertcat(
            ca.vec(P), x0, ca.vec(W), ca.vec(W_e), lbx_s, uh, uh_e, lbu, ubu, z, Z, z_e, Z_e
        )
        nlp = {"x": w, "f": J, "g": ca.vertcat(*g), "p": params}
        opts = {"ipopt.print_level": 0, "print_time": 0, "ipopt.tol": tol, "ipopt.max_iter": 500}
        self._solver = ca.nlpsol("ref", "ipopt", nlp, opts)
        self._lbg = np.concatenate([np.ravel(a) for a in lbg])
        self._ubg = np.concatenate([np.ravel(a) for a in ubg])
        self._n = dict(nx=nx, nu=nu, ns=ns, ns_e=ns_e)
        self._lbw = -np.inf * np.ones(w.shape[0])
        if ns or ns_e:  # slacks are nonnegative
            self._lbw[(N + 1) * nx + N * nu :] = 0.0
        self._w0 = None

    def solve(self, x0, P, W, W_e, lbx_soft, uh, uh_e, lbu, ubu, z, Z, z_e, Z_e, guess=None):
        """P: (N+1, npar) per-stage parameters; weights as in the acados solver."""
        n, N = self._n, self.N
        par = np.concatenate(
            [
                np.ravel(np.asarray(P).T, order="F"),
                x0,
                np.ravel(W, order="F"),
                np.ravel(W_e, order="F"),
                _pad(lbx_soft, max(len(self.ch.bx_idx), 1)),
                uh,
                uh_e,
                lbu,
                ubu,
                _pad(z, max(n["ns"], 1)),
                _pad(Z, max(n["ns"], 1)),
                _pad(z_e, max(n["ns_e"], 1)),
                _pad(Z_e, max(n["ns_e"], 1)),
            ]
        )
        nw = self._lbw.size
        w0 = np.zeros(nw) if guess is None else guess
        if guess is None:
            w0[: (N + 1) * n["nx"]] = np.tile(x0, N + 1)
        sol = self._solver(x0=w0, p=par, lbg=self._lbg, ubg=self._ubg, lbx=self._lbw)
        wopt = np.asarray(sol["x"]).ravel()
        X = wopt[: (N + 1) * n["nx"]].reshape(N + 1, n["nx"])
        U = wopt[(N + 1) * n["nx"] : (N + 1) * n["nx"] + N * n["nu"]].reshape(N, n["nu"])
        stats = self._solver.stats()
        return X, U, float(sol["f"]), stats["return_status"], wopt


def _pad(v, size: int) -> np.ndarray:
    """v as a vector of ``size`` entries (a scalar is repeated; empty becomes zeros)."""
    v = np.atleast_1d(np.asarray(v, dtype=float))
    if v.size == 0:
        return np.zeros(size)
    return np.broadcast_to(v, (size,)).copy() if v.size == 1 else v
