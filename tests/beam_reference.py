"""Generic Euler–Bernoulli beam solve, written independently of bpm_jax._bha.

Scaled beam ``u'''' = 3 q`` on ``[0, λ]`` cut at every load point; on each piece
``u = Σ_p c_p (s − x_e)^p + q s⁴/8``. Continuity of ``u, u', u''`` and the shear
jump ``[u'''] = 3 f`` at interior nodes; bit centred and oriented, last stabilizer
at the hole centre with zero moment. Solved as one dense linear system per plane.
"""

import numpy as np


def beam_solve(segments, g, f_rss, delta, q, f_contact):
    seg = np.asarray(segments, float)
    s = np.cumsum(seg)
    lam = s[-1]
    n = len(seg)
    g = np.asarray(g, float)
    loads = [(delta, np.asarray(f_rss, float))] + [(s[i], np.asarray(f_contact[i], float)) for i in range(n - 1)]
    nodes = sorted(set([0.0, lam] + [x for x, _ in loads]))
    K = len(nodes) - 1
    res = {"bit_force": [], "bit_moment": [], "ideal_force": [], "deflection": []}
    for p in range(2):
        g1 = g[0, p]
        c = [0.0] + [sum(seg[k] * (g[0, p] - g[k, p]) for k in range(1, i + 1)) for i in range(1, n)]
        cn = sum(seg[k] * (g[0, p] - g[k, p]) for k in range(1, n))
        qq = q[p]

        def basis(e, x, d):
            # d-th derivative of the 4 homogeneous terms of piece e at x, and of the particular part
            t = x - nodes[e]
            row = np.zeros(4 * K)
            for k in range(4):
                if k >= d:
                    coef = np.prod(range(k - d + 1, k + 1)) if d else 1.0
                    row[4 * e + k] = coef * t ** (k - d)
            part = qq / 8.0 * [x**4, 4 * x**3, 12 * x**2, 24 * x][d]
            return row, part

        A, b = [], []

        def eq(row, rhs):
            A.append(row)
            b.append(rhs)

        r, pp = basis(0, 0.0, 0)
        eq(r, -pp)
        r, pp = basis(0, 0.0, 1)
        eq(r, g1 - pp)
        r, pp = basis(K - 1, lam, 0)
        eq(r, cn - pp)
        r, pp = basis(K - 1, lam, 2)
        eq(r, -pp)
        for j in range(1, K):
            x = nodes[j]
            for d in range(3):
                r1, _ = basis(j, x, d)
                r0, _ = basis(j - 1, x, d)
                eq(r1 - r0, 0.0)
            r1, _ = basis(j, x, 3)
            r0, _ = basis(j - 1, x, 3)
            f = sum(fv[p] for xv, fv in loads if xv == x)
            eq(r1 - r0, 3.0 * f)
        coef = np.linalg.solve(np.array(A), np.array(b))

        def ev(x, d, e):
            r, pp = basis(e, x, d)
            return r @ coef + pp

        res["bit_force"].append(ev(0.0, 3, 0) / 3.0)
        res["bit_moment"].append(ev(0.0, 2, 0) / 3.0)
        res["ideal_force"].append(-ev(lam, 3, K - 1) / 3.0)
        defl = []
        for i in range(n - 1):
            e = nodes.index(s[i]) - 1
            defl.append(ev(s[i], 0, e) - c[i])
        res["deflection"].append(defl)
    return {
        "bit_force": np.array(res["bit_force"]),
        "bit_moment": np.array(res["bit_moment"]),
        "ideal_force": np.array(res["ideal_force"]),
        "deflection": np.array(res["deflection"]).T.reshape(n - 1, 2),
    }
