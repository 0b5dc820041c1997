"""Squirming modes, their self-induced corrections and the beat of a squirmer (model.md §3).

Steady squirmer: B1 = 3U/2, B2 = beta B1; the FCM forcing is

    H = -(4/3) pi eta a^3 B1 p   (on lap Theta),   G = (4/3) pi eta a^2 B2 (3pp - I)   (on grad Delta)

and the particle's own modes contaminate its own averages by, in closed form,

    W = -(2/(3 eta)) C H,   K = -(C/(5 eta)) G,   C = [2 pi (sD^2 + sT^2)]^(-3/2),

so V = U p - W + ∫uΔ and the rigidity target is ∫E(u)Θ = K.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..fcm.accuracy import sigma_delta, sigma_theta


def overlap_constant(a):
    """C = [2 pi (sD^2 + sT^2)]^(-3/2): the overlap integral of a particle's Δ and Θ."""
    return (2.0 * math.pi * (sigma_delta(a) ** 2 + sigma_theta(a) ** 2)) ** -1.5


def squirming_modes(a, B1, B2, p, viscosity):
    """H (n,3), G (n,3,3), W (n,3), K (n,3,3) for radii a, mode amplitudes B1, B2 (n,), p (n,3)."""
    a = np.asarray(a, float)
    B1 = np.asarray(B1, float)
    B2 = np.asarray(B2, float)
    p = np.asarray(p, float)
    eta = viscosity
    H = (-(4.0 / 3.0) * math.pi * eta * a**3 * B1)[:, None] * p
    G = ((4.0 / 3.0) * math.pi * eta * a**2 * B2)[:, None, None] * (
        3.0 * p[:, :, None] * p[:, None, :] - np.eye(3)[None]
    )
    C = overlap_constant(a)
    W = (-(2.0 / (3.0 * eta)) * C)[:, None] * H
    K = (-(C / (5.0 * eta)))[:, None, None] * G
    return H, G, W, K


@njit(cache=True)
def rotate(p, theta):
    """Rotate unit vectors p (n,3) by the rotation vectors theta = Ω dt (n,3), exactly (Rodrigues).

    An exact rotation keeps |p| = 1 to round-off however many steps are taken; the
    renormalisation only removes the round-off itself.
    """
    n = p.shape[0]
    q = np.empty((n, 3))
    for i in range(n):
        t0, t1, t2 = theta[i, 0], theta[i, 1], theta[i, 2]
        ang = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        p0, p1, p2 = p[i, 0], p[i, 1], p[i, 2]
        if ang > 0.0:
            k0, k1, k2 = t0 / ang, t1 / ang, t2 / ang
            c = math.cos(ang)
            s = math.sin(ang)
            kdp = (k0 * p0 + k1 * p1 + k2 * p2) * (1.0 - c)
            r0 = p0 * c + (k1 * p2 - k2 * p1) * s + k0 * kdp
            r1 = p1 * c + (k2 * p0 - k0 * p2) * s + k1 * kdp
            r2 = p2 * c + (k0 * p1 - k1 * p0) * s + k2 * kdp
        else:
            r0, r1, r2 = p0, p1, p2
        norm = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        q[i, 0] = r0 / norm
        q[i, 1] = r1 / norm
        q[i, 2] = r2 / norm
    return q


# The beat-averaged squirming parameter that fitted gait shapes already have. The
# C. reinhardtii shapes of model.md §3 are the paper's tuned gait, whose beta-bar the
# paper states as 0.12; it is not recomputed from them (mean(B2)/mean(B1) of the shapes
# is 0.061, <B1 B2>/<B1^2> is 0.115: the paper's averaging is not stated).
TUNED_BETA = {"chlamydomonas": 0.12}


def shape_beta(kind, U_shape, B2_shape) -> float:
    """beta of a gait's shapes as they stand: the tuned value of a fitted gait, else
    mean(B2)/mean(B1) of the shapes (custom tables), with B1 = 3U/2."""
    if kind in TUNED_BETA:
        return TUNED_BETA[kind]
    return B2_shape[0] / (1.5 * U_shape[0])


class Beat:
    """B1(t), B2(t) of every squirmer: Fourier shapes rescaled to the species' U and beta.

    Rescaling rule (model.md §3): one common factor scales the U(t) and B2(t) shapes so
    that the beat mean of U(t) equals swim_speed; then B2(t) is multiplied by
    beta / beta_shape, beta_shape the shapes' own beta (`shape_beta`: 0.12 for the
    C. reinhardtii gait, so beta = 0.12 gives the fitted gait unchanged; mean(B2)/mean(B1)
    of the shapes for a custom table, so that ratio becomes beta). B1 = 3U/2.
    """

    def __init__(self, swim_speed, beta, period, U_shape, B2_shape, phase, kinds=None):
        """Per-particle arrays swim_speed, beta, period (0 = steady), phase (radians);
        U_shape, B2_shape: lists of (mean, sin tuple, cos tuple) per particle (None = steady);
        kinds: gait kind per particle ("chlamydomonas", "fourier", ...; None = all custom)."""
        self.U = np.asarray(swim_speed, float)
        self.beta = np.asarray(beta, float)
        self.period = np.asarray(period, float)
        self.phase = np.asarray(phase, float)
        n = self.U.size
        kinds = [None] * n if kinds is None else list(kinds)
        self.steady = self.period <= 0
        H = max([max(len(s[1]), len(s[2])) for s in U_shape + B2_shape if s is not None] + [0])
        self.u_c = np.zeros((n, 1 + 2 * H))
        self.b_c = np.zeros((n, 1 + 2 * H))
        for i in range(n):
            if self.steady[i]:
                self.u_c[i, 0] = self.U[i]
                self.b_c[i, 0] = self.beta[i] * 1.5 * self.U[i]
                continue
            um, us, uc = U_shape[i]
            bm, bs, bc = B2_shape[i]
            su = self.U[i] / um  # the common factor: mean U(t) = swim_speed
            sb = 0.0 if self.beta[i] == 0 else su * self.beta[i] / shape_beta(kinds[i], U_shape[i], B2_shape[i])
            self.u_c[i, 0] = um * su
            self.b_c[i, 0] = bm * sb
            # sin and cos lists may differ in length: a missing coefficient is zero
            for k, v in enumerate(us):
                self.u_c[i, 1 + 2 * k] = v * su
            for k, v in enumerate(uc):
                self.u_c[i, 2 + 2 * k] = v * su
            for k, v in enumerate(bs):
                self.b_c[i, 1 + 2 * k] = v * sb
            for k, v in enumerate(bc):
                self.b_c[i, 2 + 2 * k] = v * sb
        self.harmonics = H

    @property
    def time_dependent(self):
        return bool(np.any(~self.steady))

    def _eval(self, c, t, span=0.0):
        """The series at t, or its mean over [t - span/2, t + span/2]: harmonic k times
        sinc(k ω span / 2), exactly (the mean of sin(k ω t' + φ) over the window)."""
        out = c[:, 0].copy()
        if self.harmonics == 0:
            return out
        w = np.where(self.steady, 0.0, 2.0 * math.pi / np.where(self.steady, 1.0, self.period))
        for k in range(self.harmonics):
            arg = (k + 1) * (w * t + self.phase)
            damp = np.sinc((k + 1) * w * span / (2.0 * math.pi))  # numpy's sinc(x) = sin(πx)/(πx)
            out += damp * (c[:, 1 + 2 * k] * np.sin(arg) + c[:, 2 + 2 * k] * np.cos(arg))
        return out

    def speed(self, t, span=0.0):
        """U at time t, or its mean over the window of width span centred on t."""
        return self._eval(self.u_c, t, span)

    def modes(self, t, span=0.0):
        """(U, B1, B2) at time t, or their means over the window of width span centred on t:
        the flow and the swimming are linear in them, so a step that uses the means moves
        the particles by the beat's exact integral over the step, at frozen configuration."""
        U = self.speed(t, span)
        return U, 1.5 * U, self._eval(self.b_c, t, span)
