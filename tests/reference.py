"""An independent, high-precision transcription of the paper's closures and Eqs. (4)-(5).

Written from the paper's Eq. (3) in terms of n and zeta (not eps), with the textbook root
of the quadratic and the naive Phi of Eq. (7): in mpmath at enough digits none of the
cancellations that forms/closures.py avoids can hurt. Nothing here imports forms/.
"""
import mpmath as mp

class PaperModel:
    def __init__(self, params, gamma=None):
        # Every constant as an mpf, so that no product (bbar**2, ...) is rounded to a double.
        self.p = type("Constants", (), {k: mp.mpf(getattr(params, k)) for k in ("bbar", "c", "R", "sigma", "a1")})
        gamma = mp.mpf(params.gamma if gamma is None else gamma)
        self.NC = 2 / mp.sqrt(3)  # at the working precision
        self.A2 = 1 - mp.sqrt(mp.mpf(3) / 8)
        alpha = mp.mpf(params.alpha)
        self.E_g = mp.mpf("3.8") * gamma * (gamma - params.gamma1) / ((1 - alpha) + mp.mpf("4.45") * (1 - alpha) ** 2)
        self.delta = mp.mpf(params.delta0) / gamma**2
        self.mu0 = mp.mpf(params.gradient_flux_coefficient)

    def density(self, zeta):
        return self.NC / zeta

    def mean_free_path(self, zeta):
        n = self.density(zeta)
        return 1 / (mp.sqrt(8) * n) * (self.NC - n) / (self.NC - self.A2 * n)

    def temperature(self, zeta, P):
        n = self.density(zeta)
        return P * (self.NC - n) / (n * (self.NC + n))

    def conductivity(self, zeta, P):
        n, lam, T = self.density(zeta), self.mean_free_path(zeta), self.temperature(zeta, P)
        return self.p.sigma * n * (self.p.a1 * lam + 1) ** 2 * mp.sqrt(T) / lam

    def theta(self, zeta):
        return ((self.NC - self.density(zeta)) / self.NC) ** self.delta

    def sqrt_energy(self, zeta, P):
        lam, T, c, bbar = self.mean_free_path(zeta), self.temperature(zeta, P), self.p.c, self.p.bbar
        a = c * mp.sqrt(T) * self.theta(zeta) / lam
        q = bbar * mp.sqrt(self.E_g) + c * T**1.5 / lam
        return (-bbar + mp.sqrt(bbar**2 + 4 * a * q)) / (2 * a)

    def source(self, zeta, P):
        n, lam, T = self.density(zeta), self.mean_free_path(zeta), self.temperature(zeta, P)
        s = self.sqrt_energy(zeta, P)
        return n * (self.p.R * T**1.5 / lam + self.p.bbar * (T / s + s - mp.sqrt(self.E_g)))

    def flux_coefficient(self, zeta, P):
        F = self.conductivity(zeta, P) * _derivative(lambda z: self.temperature(z, P), zeta)
        if self.mu0:
            lam, T = self.mean_free_path(zeta), self.temperature(zeta, P)
            F += self.mu0 * (lam + 1) ** 2 / lam * T**1.5 * _derivative(self.density, zeta)
        return F

    def eq4_terms(self, zeta, T, E):
        """The four terms of Eq. (4) at (zeta, T_h, E_v)."""
        lam, s = self.mean_free_path(zeta), mp.sqrt(E)
        collision = self.p.c * mp.sqrt(T) / lam
        return [self.p.bbar * mp.sqrt(self.E_g), -self.p.bbar * s, -collision * self.theta(zeta) * E, collision * T]

    def eq5_terms(self, zeta, T, E):
        """The four terms of Eq. (5) at uniform density."""
        lam = self.mean_free_path(zeta)
        collision = self.p.c * mp.sqrt(T) / lam
        return [-self.p.bbar * T / mp.sqrt(E), -self.p.R * T**1.5 / lam, collision * self.theta(zeta) * E, -collision * T]

    def homogeneous_pressure(self, f, P_guess):
        """P with Phi(1/f; P) = 0, from a bracket of width e^2 around P_guess (the root is unique)."""
        zeta = 1 / mp.mpf(f)

        def scaled(lnP):  # Phi / (n sqrt(T)/lambda) has no root at T = 0
            P = mp.exp(lnP)
            return self.source(zeta, P) * self.mean_free_path(zeta) / (self.density(zeta) * mp.sqrt(self.temperature(zeta, P)))

        lo, hi = mp.log(P_guess) - 1, mp.log(P_guess) + 1
        assert scaled(lo) < 0 < scaled(hi)
        root = mp.findroot(scaled, (lo, hi), solver="anderson", verify=False)
        assert scaled(root - mp.mpf(10) ** -30) < 0 < scaled(root + mp.mpf(10) ** -30)  # converged
        return mp.exp(root)


def _derivative(function, zeta):
    # Central difference with a step far inside (1, zeta): error ~ 1e-40 relative.
    h = mp.mpf(10) ** -20 * min(zeta - 1, 1)
    return (function(zeta + h) - function(zeta - h)) / (2 * h)


def relative_residual(terms):
    return abs(mp.fsum(terms)) / max(abs(t) for t in terms)
