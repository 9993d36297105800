"""Loss terms of the morph, each a pure function of jet values (a 0-d mean); weights in
:class:`~drskel.morph.config.MorphConfig` ([VPM]: 1e5 / 1e4 / 10 / 1).

* :func:`level_set`: mean (d_t f + <grad f, V>)^2 over space-time (the level-set equation: S_t moves with V);
* :func:`dirichlet`: mean (f(x, i) - g_i(x))^2 at t = i, box and surface points;
* :func:`neumann`: mean 1 - cos(grad f(x, i), grad g_i(x)) at t = i;
* :func:`eikonal`: mean (|grad f| - 1)^2 over space-time;
* :func:`kinetic`: mean |V|^2 over space-time (the kinetic energy of the flow [BB]: among the flows that carry
  S0 onto S1 it prefers the constant-speed, least-deforming one, e.g. the rigid motion of a translation);
* :func:`killing`: mean |sym J_x V|_F^2 over space-time, the as-Killing-as-possible energy of the flow [AKVF]
  (0 exactly for a rigid motion's velocity; it penalises the stretch that volume preservation allows).
"""

from __future__ import annotations

import drjit as dr

from drskel.nn import jets

TERMS = ("lse", "dirichlet", "neumann", "eikonal", "kinetic", "killing")

_TINY = 1e-20


def lse_residual(dt, grad_columns, V):
    """d_t f + <grad f, V>, (N,)."""
    return dt + sum(g * v for g, v in zip(grad_columns, V))


def level_set(dt, grad_columns, V):
    """mean (d_t f + <grad f, V>)^2."""
    r = lse_residual(dt, grad_columns, V)
    return dr.mean(r * r)


def dirichlet(f, g):
    """mean (f - g)^2 against the target's values g (N,)."""
    r = f - g
    return dr.mean(r * r)


def neumann(grad_columns, target_columns):
    """mean 1 - cos(grad f, grad g) (the target's gradient need not be unit)."""
    dot = sum(a * b for a, b in zip(grad_columns, target_columns))
    na = sum(a * a for a in grad_columns)
    nb = sum(b * b for b in target_columns)
    return dr.mean(1.0 - dot / dr.sqrt(dr.maximum(na * nb, _TINY)))


def eikonal(grad_columns, weights=None):
    """mean (|grad f| - 1)^2 (times ``weights`` (N,) point by point when given)."""
    r = dr.sqrt(dr.maximum(sum(g * g for g in grad_columns), _TINY)) - 1.0
    return dr.mean(r * r if weights is None else weights * r * r)


def kinetic(V):
    """mean |V|^2."""
    return dr.mean(sum(v * v for v in V))


def killing(jacobian):
    """mean |(J + J^T) / 2|_F^2 from V's Jacobian J[i][k] = d_i V_k."""
    return dr.mean(0.25 * jets.strain_square(jacobian))
